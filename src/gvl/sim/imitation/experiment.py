"""The closed loop as one resumable grid: (selection x training seed) jobs, a table, a figure.

Each job trains one policy on one selection with one seed and evaluates it in the
simulator; it lives in its own directory (`jobs/<selection>/seed-<n>/`) and is finished
when its `result.json` exists (written last, atomically), so a killed experiment loses at
most the job in progress and a rerun skips the finished ones. A worker holds a job's
`claim` (an advisory file lock, released by the kernel even on kill -9) while it works,
so the same command started twice shares the grid between two processes (two cores).

An experiment directory records its settings in `experiment.json`; resuming it with
other settings is refused, since the table would then mix two experiments. The one
change allowed is adding a scored run to an experiment started with `--oracle-only`:
its all-data and oracle jobs do not depend on any run, so they stay valid.
"""
from __future__ import annotations

import csv
import fcntl
import json
import math
import os
import re
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from gvl.apps.metrics import PAPER_THRESHOLDS
from gvl.apps.weights import WeightSettings
from gvl.errors import InputError
from gvl.sim.generate import SUMMARY, read_manifest
from gvl.sim.imitation import selections as sel
from gvl.sim.imitation.bc import TrainSettings, train_bc
from gvl.sim.imitation.evaluate import evaluate
from gvl.sim.imitation.intervals import seed_interval, wilson_interval
from gvl.sim.imitation.transitions import Transitions, load_transitions

SETTINGS_FILE = "experiment.json"
RESULTS = "results.csv"
SUMMARY_TABLE = "summary.csv"
FIGURE = "success_vs_threshold.png"
LEROBOT_SCRIPT = "lerobot_train.sh"
MLP = "mlp"
POLICIES = (MLP, "act", "diffusion")  # gvl's MLP, or LeRobot's own ACT / Diffusion Policy (lerobot_policy.py)


@dataclass(frozen=True)
class ExperimentConfig:
    """What decides the numbers; the defaults are the CPU configuration (README)."""

    thresholds: tuple[float, ...] = PAPER_THRESHOLDS
    seeds: tuple[int, ...] = (0, 1, 2)
    train: TrainSettings = field(default_factory=TrainSettings)
    eval_episodes: int = 25  # per task, so 2 tasks give 50 rollouts per policy
    horizon: int | None = None  # control steps per evaluation episode; default: the generation's
    awr_tau: float = 100.0  # per-frame progress gains at 80 frames/s are ~0.01: tau 100 gives weights ~e^1
    awr_clip: tuple[float, float] = (0.0, 20.0)
    rabc_chunk: int = 20  # RA-BC's progress horizon in frames (LeRobot takes the policy's chunk: ACT's here)
    rabc_kappa: float = 0.01  # LeRobot's default
    eval_seed: int = 0
    policy: str = MLP

    def validate(self) -> None:
        if not self.seeds or self.eval_episodes < 1 or self.train.steps < 1 or self.awr_clip[0] > self.awr_clip[1]:
            raise InputError("need at least one seed, one evaluation episode, one training step and clip lo <= hi")
        if self.policy not in POLICIES:
            raise InputError(f"unknown policy {self.policy!r}; known: {', '.join(POLICIES)}")
        if self.policy != MLP:  # before any scoring: a missing LeRobot should not cost a scored run first
            from gvl.sim.imitation.lerobot_policy import require_lerobot

            require_lerobot(self.policy)

    def to_json(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))


@dataclass(frozen=True)
class Job:
    selection: sel.Selection
    seed: int

    @property
    def slug(self) -> str:
        return f"{re.sub(r'[^A-Za-z0-9.-]+', '_', self.selection.name).strip('_')}/seed-{self.seed}"


@dataclass
class ExperimentResult:
    root: Path
    rows: list[dict[str, Any]]
    summary: list[dict[str, Any]]
    figure: Path | None
    seconds: float
    notes: list[str] = field(default_factory=list)  # e.g. a selection left out, and why


def frame_progress(run_dir: Path) -> dict[tuple[int, int], float]:
    """(episode, frame) -> the run's per-frame progress (`gvl.progress` of the LeRobot score it wrote)."""
    from gvl.apps.weights import run_score_path
    from gvl.runs.scores import PROGRESS, read_score

    table = read_score(run_score_path(run_dir))
    return {(int(e), int(f)): float(v) for e, f, v in zip(table["episode_index"].to_numpy(),
                                                          table["frame_index"].to_numpy(),
                                                          table[PROGRESS].to_numpy(zero_copy_only=False))}


def build_selections(dataset: Path, transitions: Transitions, manifest: Sequence[dict], run_dir: Path | None,
                     config: ExperimentConfig) -> tuple[list[sel.Selection], list[str]]:
    """All data and the oracle always; with a scored run, VOC filtering at each threshold, AWR and
    (with LeRobot >= 0.7) RA-BC. Returns the selections and notes on any left out."""
    from gvl.apps.weights import run_score_path
    from gvl.sim.imitation.rabc import rabc, rabc_unavailable

    episodes = transitions.episode_index
    chosen, notes = [sel.all_data(episodes), sel.oracle(episodes, manifest)], []
    if run_dir is not None:
        from gvl.apps.rundir import load_run

        run = load_run(run_dir)
        chosen += [sel.voc_filtered(episodes, run, t) for t in config.thresholds]
        settings = WeightSettings(tau=config.awr_tau, clip=tuple(config.awr_clip))
        chosen.append(sel.awr(episodes, transitions.frame_index, frame_progress(run_dir), settings))
        if (why := rabc_unavailable()) is None:
            chosen.append(rabc(dataset, run_score_path(run_dir), transitions, chunk_size=config.rabc_chunk,
                               kappa=config.rabc_kappa))
        else:
            notes.append(why)
    return chosen, notes


def _write_json(path: Path, document: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(document, indent=2))
    os.replace(tmp, path)  # atomic: a job is either finished or not


def train_policy(config: ExperimentConfig, dataset: Path, transitions: Transitions, weights: np.ndarray,
                 seed: int) -> tuple[Callable[[np.ndarray], np.ndarray], dict[str, float], str]:
    """The configured policy trained on frames drawn by `weights`: (policy, losses, file it saves to)."""
    if config.policy == MLP:
        policy, loss = train_bc(transitions.observations, transitions.actions, weights, config.train, seed)
        return policy, {"final_loss": loss}, "policy.pt"
    from gvl.sim.imitation.lerobot_policy import train_lerobot_policy

    policy, losses = train_lerobot_policy(config.policy, dataset, transitions, weights, config.train, seed)
    return policy, losses, "policy"  # a LeRobot checkpoint folder


def run_job(job: Job, dataset: Path, transitions: Transitions, successes: dict[int, bool], tasks: Sequence[str],
            horizon: int, config: ExperimentConfig, folder: Path) -> dict[str, Any]:
    """Train, save, evaluate one policy; returns (and writes) its results row."""
    folder.mkdir(parents=True, exist_ok=True)
    s = job.selection
    if not s.weights.any():
        row = {"status": "empty selection"}
    else:
        started = time.perf_counter()
        policy, losses, saved = train_policy(config, dataset, transitions, s.weights, job.seed)
        trained = time.perf_counter()
        policy.save(folder / saved)
        evaluations = evaluate(policy, tasks, tasks, episodes=config.eval_episodes, horizon=horizon,
                               seed=config.eval_seed)
        done = time.perf_counter()
        n, k = sum(e.episodes for e in evaluations), sum(e.successes for e in evaluations)
        row = {"status": "ok", "successes": k, "eval_episodes": n, "success_rate": k / n, **losses,
               "train_seconds": round(trained - started, 2), "eval_seconds": round(done - trained, 2),
               **{f"success_rate.{e.task}": e.successes / e.episodes for e in evaluations}}
    kept_good = sum(successes.get(e, False) for e in s.episodes)
    row = {"selection": s.name, "method": s.method, "threshold": s.threshold, "seed": job.seed, "policy": config.policy,
           "kept_episodes": len(s.episodes), "kept_successful": kept_good,
           "kept_precision": kept_good / len(s.episodes) if s.episodes else None, **row}
    _write_json(folder / "result.json", row)
    return row


@contextmanager
def claim(folder: Path) -> Iterator[bool]:
    """Hold `folder`'s job lock if no other worker does; yields whether this one got it."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "claim", "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def open_experiment(root: Path, config: ExperimentConfig, dataset: Path, run_dir: Path | None) -> None:
    """Create or resume `root`; refuse to resume an experiment made with other settings."""
    settings = {"dataset": str(dataset.resolve()), "run": str(run_dir.resolve()) if run_dir else None,
                "config": config.to_json()}
    path = root / SETTINGS_FILE
    if path.is_file():
        previous = json.loads(path.read_text())
        # A setting added since the experiment was made takes its default (what the experiment did then).
        previous["config"] = {**ExperimentConfig().to_json(), **previous["config"]}
        if previous.get("run") is None:  # an oracle-only start: a run may be added
            previous["run"] = settings["run"]
        if previous != settings:
            changed = sorted(k for k in settings if previous.get(k) != settings[k])
            raise InputError(f"{path}: this experiment was made with other settings ({', '.join(changed)}); "
                             "use another output folder")
    root.mkdir(parents=True, exist_ok=True)
    _write_json(path, settings)


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per selection: mean success rate over seeds with its 95% t-interval, and pooled Wilson interval."""
    out = []
    for name in dict.fromkeys(r["selection"] for r in rows):
        mine = [r for r in rows if r["selection"] == name and r["status"] == "ok"]
        first = next(r for r in rows if r["selection"] == name)
        entry = {k: first[k] for k in ("selection", "method", "threshold", "kept_episodes", "kept_successful",
                                       "kept_precision")}
        entry["policy"] = first.get("policy", MLP)  # rows written before --policy existed trained the MLP
        if mine:
            mean, lo, hi = seed_interval([r["success_rate"] for r in mine])
            k, n = sum(r["successes"] for r in mine), sum(r["eval_episodes"] for r in mine)
            w_lo, w_hi = wilson_interval(k, n)
            entry.update(seeds=len(mine), success_rate=round(mean, 4), ci_low=round(lo, 4), ci_high=round(hi, 4),
                         successes=k, rollouts=n, wilson_low=round(w_lo, 4), wilson_high=round(w_hi, 4))
        else:
            entry.update(seeds=0, success_rate=None)
        out.append(entry)
    return out


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    columns = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)


def write_tables(root: Path, rows: Sequence[dict[str, Any]], summary: Sequence[dict[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    _write_csv(root / RESULTS, rows)
    _write_csv(root / SUMMARY_TABLE, summary)
    pq.write_table(pa.Table.from_pylist(list(rows)), root / "results.parquet")


def lerobot_train_script(dataset: Path, root: Path, chosen: Sequence[sel.Selection], seeds: Sequence[int],
                         policy: str = "act") -> str:
    """The same filtered selections as `lerobot-train` runs (ACT, or Diffusion Policy), for a machine with a GPU.

    A filter is LeRobot's own `--dataset.episodes=[...]`; the policy sees the state inputs and the
    camera. AWR and RA-BC have no such form (lerobot-train weighs frames only for policies with
    per-sample losses), so they are left out here.
    """
    lines = ["#!/bin/sh", f"# {policy} on each filtered selection (GPU); evaluate with lerobot-eval or gvl's rollouts.",
             "set -e"]
    for s in chosen:
        if s.method in (sel.AWR, sel.RABC):
            continue
        for seed in seeds:
            lines.append(
                f"lerobot-train --dataset.repo_id=local/{dataset.name} --dataset.root={dataset.resolve()} "
                f"--dataset.episodes='[{','.join(map(str, s.episodes))}]' --policy.type={policy} --policy.device=cuda "
                f"--policy.push_to_hub=false --seed={seed} --steps=100000 --batch_size=8 "
                f"--output_dir={(root / 'lerobot' / Job(s, seed).slug).resolve()}")
    return "\n".join(lines) + "\n"


def run_experiment(dataset: str | Path, out: str | Path, config: ExperimentConfig = ExperimentConfig(), *,
                   run_dir: str | Path | None = None,
                   on_job: Callable[[Job, dict[str, Any] | None, int, int], None] | None = None) -> ExperimentResult:
    """Every (selection, seed) job not yet finished in `out`, then the tables and the figure.

    `on_job(job, row, done, total)` is called before each job (row None) and after it.
    """
    from gvl.sim import require_sim
    from gvl.sim.imitation.figure import plot_success_vs_threshold

    require_sim()
    config.validate()
    dataset, root = Path(dataset), Path(out)
    run_dir = Path(run_dir) if run_dir is not None else None
    manifest = read_manifest(dataset)
    generation = json.loads((dataset / SUMMARY).read_text())["config"] if (dataset / SUMMARY).is_file() else {}
    tasks = list(generation.get("tasks") or dict.fromkeys(r["task"] for r in manifest))
    horizon = config.horizon or int(generation.get("horizon", 150))
    open_experiment(root, config, dataset, run_dir)
    started = time.perf_counter()
    transitions = load_transitions(dataset)
    successes = {int(r["episode_index"]): bool(r["success"]) for r in manifest}
    chosen, notes = build_selections(dataset, transitions, manifest, run_dir, config)
    script_policy = "act" if config.policy == MLP else config.policy
    (root / LEROBOT_SCRIPT).write_text(lerobot_train_script(dataset, root, chosen, config.seeds, script_policy))
    jobs = [Job(s, seed) for seed in config.seeds for s in chosen]  # seed-major: a first look at every selection early
    for done, job in enumerate(jobs):
        folder = root / "jobs" / job.slug
        with claim(folder) as mine:
            if not mine or (folder / "result.json").is_file():
                continue  # finished, or another worker is on it
            if on_job:
                on_job(job, None, done, len(jobs))
            row = run_job(job, dataset, transitions, successes, tasks, horizon, config, folder)
            if on_job:
                on_job(job, row, done + 1, len(jobs))
    rows = [json.loads(p.read_text()) for job in jobs if (p := root / "jobs" / job.slug / "result.json").is_file()]
    summary = summarize(rows)
    write_tables(root, rows, summary)
    figure = plot_success_vs_threshold(summary, root / FIGURE)
    if run_dir is not None:  # so `gvl report RUN_DIR` shows what the run's values did for policies
        from gvl.apps.report import POLICY_EXPERIMENT

        _write_json(run_dir / POLICY_EXPERIMENT, {"experiment": str(root.resolve()), "summary": summary,
                                                  "figure": str(figure.resolve())})
    return ExperimentResult(root, rows, summary, figure, time.perf_counter() - started, notes)

"""LeRobot 0.7.1's own ACT inside gvl's experiment (`gvl sim experiment --policy act`): training
windows as LeRobot builds them, a job trained through the experiment's path, its checkpoint a
LeRobot checkpoint whose rollouts the simulator judges, and a rerun that skips it."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from lerobot.datasets.utils import delta_window

from gvl.sim.imitation.lerobot_policy import droppable_tail, episode_bounds, frame_windows


def test_training_windows_are_lerobots_delta_windows():
    episodes = np.repeat(np.arange(4), [5, 1, 12, 7])
    start, end = episode_bounds(episodes)
    anchors = np.arange(len(episodes))
    for deltas in ([-1, 0], list(range(20)), list(range(-1, 15))):
        rows, pad = frame_windows(anchors, deltas, start, end)
        for a in anchors:
            theirs, their_pad = delta_window(int(a), deltas, int(start[a]), int(end[a]))
            assert rows[a].tolist() == theirs and pad[a].tolist() == their_pad.tolist()
    assert droppable_tail(episodes, 2).tolist()[:6] == [False, False, False, True, True, True]


@pytest.fixture(scope="module")
def tiny_actions_set(tmp_path_factory):
    pytest.importorskip("metaworld")
    root = tmp_path_factory.mktemp("act") / "set"
    # In a child process: LeRobot, imported here first, leaves MuJoCo without the headless EGL backend.
    done = subprocess.run([sys.executable, "-m", "gvl", "sim", "generate", "-o", str(root), "--tasks", "reach",
                           "--kinds", "expert,misaimed", "--episodes-per-kind", "2", "--camera", "corner",
                           "--size", "32", "--horizon", "60", "--actions"],
                          capture_output=True, text=True, timeout=240, env={**os.environ, "MUJOCO_GL": "egl"})
    assert done.returncode == 0, done.stderr[-2000:]
    return root


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_act_trains_in_the_experiment_and_its_checkpoint_is_judged_by_the_simulator(tiny_actions_set, tmp_path):
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from gvl.sim.imitation.bc import TrainSettings
    from gvl.sim.imitation.evaluate import evaluate
    from gvl.sim.imitation.experiment import ExperimentConfig, run_experiment
    from gvl.sim.imitation.lerobot_policy import LeRobotPolicy

    config = ExperimentConfig(seeds=(0,), train=TrainSettings(steps=60, batch_size=32), eval_episodes=2, horizon=40,
                              policy="act")
    out = tmp_path / "exp"
    result = run_experiment(tiny_actions_set, out, config)
    rows = {r["selection"]: r for r in result.rows}
    assert set(rows) == {"all", "oracle"}  # oracle-only: no run given
    for row in rows.values():
        assert row["status"] == "ok" and np.isfinite(row["final_loss"]) and row["final_loss"] < row["initial_loss"]
        assert row["eval_episodes"] == 2 and 0 <= row["successes"] <= 2

    # The saved job is a LeRobot checkpoint; loaded back, the simulator gives it the same successes.
    folder = out / "jobs" / "oracle" / "seed-0" / "policy"
    policy = ACTPolicy.from_pretrained(folder)
    preprocessor, postprocessor = make_pre_post_processors(policy.config, pretrained_path=folder)
    assert policy.config.input_features.keys() == {"observation.state", "observation.environment_state"}
    again = evaluate(LeRobotPolicy(policy, preprocessor, postprocessor, 39), ["reach"], ["reach"],
                     episodes=2, horizon=40, seed=config.eval_seed)
    assert again[0].successes == rows["oracle"]["successes"]

    stamps = {p: p.stat().st_mtime_ns for p in out.glob("jobs/*/*/result.json")}
    started = []
    run_experiment(tiny_actions_set, out, config, on_job=lambda job, row, done, total: started.append(job))
    assert started == [] and {p: p.stat().st_mtime_ns for p in out.glob("jobs/*/*/result.json")} == stamps
    assert json.loads((out / "experiment.json").read_text())["config"]["policy"] == "act"


def test_the_rabc_selection_is_lerobots_rabc_weights_of_gvls_score(tiny_actions_set, tmp_path):
    import torch
    from lerobot.datasets import LeRobotDataset
    from lerobot.rewards import RABCWeights

    from gvl.sim.generate import read_manifest
    from gvl.sim.imitation.experiment import ExperimentConfig, build_selections
    from gvl.sim.imitation.transitions import load_transitions
    from gvl.sources.datasets import open_dataset
    from tests.apps_runs import Episode, write_run

    manifest = read_manifest(tiny_actions_set)
    # Experts' values rise, the misaimed experts' rise then fall: RA-BC gives their late frames no weight.
    shapes = {"expert": [0.0, 0.3, 0.6, 1.0], "misaimed": [0.0, 0.5, 0.2, 0.1]}
    run = write_run(tmp_path / "run", [Episode(shapes[m["kind"]], num_frames=m["num_frames"]) for m in manifest],
                    dataset=open_dataset(tiny_actions_set))
    assert (tiny_actions_set / "scores" / "gvl.parquet").is_file()  # where gvl score puts it, and LeRobot reads it
    transitions = load_transitions(tiny_actions_set)
    config = ExperimentConfig()
    chosen, notes = build_selections(tiny_actions_set, transitions, manifest, run, config)
    rabc = next(s for s in chosen if s.method == "rabc")
    assert notes == [] and [s.method for s in chosen][-2:] == ["awr", "rabc"]

    dataset = LeRobotDataset(f"{tiny_actions_set.parent.name}/{tiny_actions_set.name}", root=tiny_actions_set)
    weighter = RABCWeights(dataset, score_name="gvl", signal_name="gvl.progress", chunk_size=config.rabc_chunk,
                           kappa=config.rabc_kappa, device=torch.device("cpu"))
    for episode in dataset.meta.episodes:
        e, start, stop = episode["episode_index"], episode["dataset_from_index"], episode["dataset_to_index"]
        theirs, _ = weighter.compute_batch_weights({"index": torch.arange(start, stop)})
        mine = transitions.episode_index == e
        assert transitions.frame_index[mine].tolist() == list(range(stop - start))  # frames line up
        np.testing.assert_allclose(rabc.weights[mine], theirs.numpy(), rtol=1e-6)
    misaimed = np.isin(transitions.episode_index, [m["episode_index"] for m in manifest if m["kind"] == "misaimed"])
    assert (rabc.weights[misaimed] == 0).mean() > 0.3 and (rabc.weights[~misaimed] > 0).mean() > 0.9

    # A run whose score is in its own folder (a sim set scored with reference goals): the same weights.
    elsewhere = write_run(tmp_path / "run-elsewhere", [Episode(shapes[m["kind"]], num_frames=m["num_frames"])
                                                       for m in manifest])
    assert (elsewhere / "scores" / "gvl.parquet").is_file()
    again, notes = build_selections(tiny_actions_set, transitions, manifest, elsewhere, config)
    np.testing.assert_allclose(next(s for s in again if s.method == "rabc").weights, rabc.weights, rtol=1e-6)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_diffusion_policy_trains_on_sampled_windows_and_rolls_out(tiny_actions_set):
    pytest.importorskip("diffusers")  # LeRobot's `diffusion` extra
    from gvl.sim.imitation.bc import TrainSettings
    from gvl.sim.imitation.evaluate import evaluate
    from gvl.sim.imitation.lerobot_policy import train_lerobot_policy
    from gvl.sim.imitation.transitions import load_transitions

    transitions = load_transitions(tiny_actions_set)
    policy, losses = train_lerobot_policy("diffusion", tiny_actions_set, transitions, np.ones(len(transitions)),
                                          TrainSettings(steps=80, batch_size=64), seed=0)
    assert np.isfinite(losses["final_loss"]) and losses["final_loss"] < losses["initial_loss"]
    assert policy.policy.config.n_obs_steps == 2 and policy.policy.config.horizon == 16
    result = evaluate(policy, ["reach"], ["reach"], episodes=2, horizon=20, seed=0)
    assert result[0].episodes == 2 and 0 < result[0].steps <= 40

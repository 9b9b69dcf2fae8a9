"""LeRobot 0.7.1's own training (`lerobot-train`) on a `gvl sim generate --actions` set, on this CPU.

Run in the Python 3.12 venv: `.venv312/bin/python benchmarks/lerobot_train_cpu.py DATASET [--steps 40]`.
For each policy (ACT, Diffusion Policy; LeRobot's default architectures, no pretrained
backbone, camera + `observation.state` + `observation.environment_state`, batch 8,
`--num_workers=0`), it starts `lerobot-train` as a user would and timestamps every line of
its log: set-up is the time from the command's start to LeRobot's "Start offline training"
line (imports, dataset, policy, optimizer), steps/s is measured between the first and the
last logged step (so set-up is not in it). Prints a Markdown table; the load average is
printed beside it, since the machine is shared.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

POLICIES = {
    "act": ["--policy.type=act", "--policy.pretrained_backbone_weights=null"],
    "diffusion": ["--policy.type=diffusion", "--policy.pretrained_backbone_weights=null"],
}
STEP = re.compile(r"step:(\d+)\S*\s.*?step_s:([\d.]+)")


def lerobot_train_command(dataset: Path, policy: str, steps: int, log_freq: int, output: Path) -> list[str]:
    return [sys.executable, "-m", "lerobot.scripts.lerobot_train", f"--dataset.repo_id=local/{dataset.name}",
            f"--dataset.root={dataset}", *POLICIES[policy], "--policy.device=cpu", "--policy.push_to_hub=false",
            "--batch_size=8", "--num_workers=0", f"--steps={steps}", f"--log_freq={log_freq}",
            "--save_checkpoint=false", "--env_eval_freq=0", f"--output_dir={output}", "--job_name=gvl-cpu-bench"]


def measure(dataset: Path, policy: str, steps: int, log_freq: int) -> dict[str, float]:
    """One `lerobot-train` run: set-up seconds, steps/s after set-up, LeRobot's own mean step_s."""
    with tempfile.TemporaryDirectory() as tmp:
        command = lerobot_train_command(dataset, policy, steps, log_freq, Path(tmp) / "train")
        started = time.monotonic()
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                   env={**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"})
        setup, logged, tail = None, [], []
        for line in process.stdout:
            now = time.monotonic() - started
            tail = (tail + [line])[-30:]
            if setup is None and "Start offline training" in line:
                setup = now
            if match := STEP.search(line):
                logged.append((now, int(match.group(1)), float(match.group(2))))
        if process.wait(timeout=60) != 0 or setup is None or len(logged) < 2:
            raise RuntimeError(f"lerobot-train {policy} failed:\n{''.join(tail)}")
    (t0, s0, _), (t1, s1, step_s) = logged[0], logged[-1]
    return {"setup_s": setup, "steps_per_s": (s1 - s0) / (t1 - t0), "lerobot_step_s": step_s,
            "total_s": time.monotonic() - started}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--log-freq", type=int, default=10)
    parser.add_argument("--policy", action="append", choices=sorted(POLICIES))
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()}", flush=True)
    rows = []
    for policy in args.policy or list(POLICIES):
        result = measure(args.dataset.resolve(), policy, args.steps, args.log_freq)
        rows.append((policy, result, os.getloadavg()))
        print(policy, result, flush=True)
    print("\n| policy | set-up to first step | steps/s (batch 8) | LeRobot's step_s | load average after |")
    print("|---|---|---|---|---|")
    for policy, r, load in rows:
        print(f"| {policy} | {r['setup_s']:.0f} s | {r['steps_per_s']:.2f} | {r['lerobot_step_s']:.2f} s | "
              f"{', '.join(f'{x:.1f}' for x in load)} |")


if __name__ == "__main__":
    main()

"""Trained policies rolled out in Meta-World: success counted by the simulator.

Each evaluation episode is a fresh scene, drawn from a seed that no generated episode
uses (`episode_seed(..., kind="evaluation", ...)`); every policy of an experiment meets
the same scenes, so differences between selections are not differences in luck. An
episode succeeds when the simulator's `info["success"]` is set at any step within the
horizon (Meta-World's own success flag; the episode ends there). A policy with a `reset`
method (LeRobot's, with its action queue) is reset before every episode.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from gvl.sim.generate import episode_seed, task_one_hot
from gvl.sim.rollout import make_env, reset_scene
from gvl.sim.tasks import get_tasks

EVALUATION = "evaluation"  # the seed tag of evaluation scenes; never a generated kind


@dataclass(frozen=True)
class Evaluation:
    task: str
    episodes: int
    successes: int
    steps: int  # control steps simulated


def evaluation_seeds(base: int, task: str, episodes: int) -> list[int]:
    return [episode_seed(base, task, EVALUATION, i) for i in range(episodes)]


def evaluate(policy: Callable[[np.ndarray], np.ndarray], tasks: Sequence[str], all_tasks: Sequence[str], *,
             episodes: int, horizon: int, seed: int) -> list[Evaluation]:
    """Roll `policy` out `episodes` times per task; its input is the observation + task one-hot over `all_tasks`."""
    results = []
    for task in get_tasks(tasks):
        env = make_env(task)
        one_hot = task_one_hot(tuple(all_tasks), task.name)
        successes = steps = 0
        reset = getattr(policy, "reset", None)
        try:
            for scene_seed in evaluation_seeds(seed, task.name, episodes):
                obs = reset_scene(env, scene_seed)
                if reset is not None:
                    reset()
                for _ in range(horizon):
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        obs, _, _, _, info = env.step(policy(np.concatenate([obs, one_hot]).astype(np.float32)))
                    steps += 1
                    if info["success"]:
                        successes += 1
                        break
        finally:
            env.close()
        results.append(Evaluation(task.name, episodes, successes, steps))
    return results

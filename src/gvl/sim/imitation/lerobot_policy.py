"""LeRobot's own ACT and Diffusion Policy inside gvl's loop (`gvl sim experiment --policy act|diffusion`).

The policy is built as `lerobot-train` builds it: `make_policy_config` -> `make_policy` with the
dataset's metadata (features, shapes), and `make_pre_post_processors` with the dataset's
`meta/stats.json` for normalisation. What differs is where the training frames come from:
gvl's `WeightedFrameSampler` draws each anchor frame with probability proportional to the
selection's weight, so filtering, AWR and RA-BC weigh ACT and Diffusion Policy exactly as
they weigh the MLP (LeRobot 0.7's own sample weighting needs per-sample losses, which these
two policies do not have). Each anchor carries the windows of frames the policy asks for
(its delta indices: ACT's action chunk, Diffusion's observation history and action
horizon), clamped to the episode with `<key>_is_pad` flags, as a LeRobotDataset item has
them. Rollouts go through `select_action` (LeRobot's action queue), reset every episode.

The inputs are `observation.state` and `observation.environment_state` (the camera is left
out: the CPU configuration). LeRobot >= 0.7 needs Python >= 3.12; without it the command
says what to install.
"""
from __future__ import annotations

import importlib
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from gvl.errors import InputError
from gvl.sim.generate import ACTION_KEY, STATE_KEY, TASK_STATE_KEY
from gvl.sim.imitation.bc import TrainSettings
from gvl.sim.imitation.sampler import WeightedFrameSampler
from gvl.sim.imitation.transitions import Transitions

LEROBOT_POLICIES = ("act", "diffusion")
INSTALL = "pip install 'lerobot[dataset]==0.7.1' on Python >= 3.12 (Diffusion Policy also 'lerobot[diffusion]')"

# Small architectures for two CPU cores; every other field is LeRobot's default.
CPU_ARCHITECTURE: dict[str, dict[str, Any]] = {
    "act": {"dim_model": 64, "n_heads": 4, "dim_feedforward": 256, "n_encoder_layers": 2, "n_decoder_layers": 1,
            "n_vae_encoder_layers": 2, "latent_dim": 16, "chunk_size": 20, "n_action_steps": 10,
            "optimizer_lr": 1e-4, "optimizer_lr_backbone": 1e-4},
    "diffusion": {"horizon": 16, "n_action_steps": 8, "drop_n_last_frames": 7, "down_dims": (64, 128),
                  "diffusion_step_embed_dim": 64, "noise_scheduler_type": "DDIM", "num_inference_steps": 10},
}
LOSS_WINDOW = 10  # the reported final loss is the mean of the last steps' losses (one batch is noisy)


def require_lerobot(kind: str) -> None:
    """Refuse, naming what to install, unless LeRobot >= 0.7 (and for Diffusion, diffusers) imports here."""
    if kind not in LEROBOT_POLICIES:
        raise InputError(f"unknown LeRobot policy {kind!r}; known: {', '.join(LEROBOT_POLICIES)}")
    from gvl.runs.score_target import lerobot_version

    version = lerobot_version()
    if (version or (0, 0)) < (0, 7):
        installed = "none" if version is None else "{}.{}".format(*version)
        raise InputError(f"--policy {kind} trains LeRobot's own policy and needs LeRobot >= 0.7 "
                         f"(installed: {installed}): {INSTALL}")
    needed = ["lerobot.policies.factory", "lerobot.datasets"] + (["diffusers"] if kind == "diffusion" else [])
    for module in needed:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise InputError(f"--policy {kind}: cannot import {module} ({error}): {INSTALL}") from error


def episode_bounds(episode_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row's episode as [start, end) row positions (rows ordered by episode, as a LeRobot set is)."""
    changes = np.flatnonzero(np.diff(episode_index)) + 1
    starts = np.concatenate([[0], changes])
    ends = np.concatenate([changes, [len(episode_index)]])
    lengths = ends - starts
    return np.repeat(starts, lengths), np.repeat(ends, lengths)


def frame_windows(anchors: np.ndarray, deltas: Sequence[int], start: np.ndarray,
                  end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows `anchor + delta` clamped to the anchor's episode, and where they were padded.

    LeRobot's `delta_window` for a whole batch of anchors at once: positions outside the
    episode repeat its first or last row and are flagged, so a loss can mask them.
    """
    positions = anchors[:, None] + np.asarray(deltas, dtype=np.int64)[None, :]
    lo, hi = start[anchors][:, None], end[anchors][:, None]
    return np.clip(positions, lo, hi - 1), (positions < lo) | (positions >= hi)


def droppable_tail(episode_index: np.ndarray, drop_last: int) -> np.ndarray:
    """True for each episode's last `drop_last` frames, which LeRobot's sampler never draws as anchors."""
    _, end = episode_bounds(episode_index)
    return np.arange(len(episode_index)) >= end - drop_last


class WindowedBatches:
    """Training batches as LeRobot's dataloader gives them, for anchors chosen by gvl's sampler."""

    def __init__(self, transitions: Transitions, state_dim: int, delta_indices: dict[str, Sequence[int] | None]):
        self.columns = {STATE_KEY: transitions.observations[:, :state_dim],
                        TASK_STATE_KEY: transitions.observations[:, state_dim:], ACTION_KEY: transitions.actions}
        self.deltas = delta_indices
        self.start, self.end = episode_bounds(transitions.episode_index)

    def __call__(self, anchors: np.ndarray) -> dict[str, Any]:
        import torch

        batch: dict[str, Any] = {"index": torch.as_tensor(anchors)}
        for key, column in self.columns.items():
            deltas = self.deltas.get(key)
            if deltas is None:
                batch[key] = torch.as_tensor(column[anchors])
            else:
                rows, pad = frame_windows(anchors, deltas, self.start, self.end)
                batch[key] = torch.as_tensor(column[rows])
                batch[f"{key}_is_pad"] = torch.as_tensor(pad)
        return batch


class LeRobotPolicy:
    """A trained LeRobot policy as gvl's evaluation calls it: one observation vector in, one action out."""

    def __init__(self, policy, preprocessor, postprocessor, state_dim: int):
        self.policy, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor
        self.state_dim = state_dim

    def reset(self) -> None:
        """A new episode: empty the action queue (and Diffusion's observation history)."""
        self.policy.reset()
        self.preprocessor.reset()
        self.postprocessor.reset()

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        import torch

        x = torch.as_tensor(observation, dtype=torch.float32)[None]
        batch = self.preprocessor({STATE_KEY: x[:, :self.state_dim], TASK_STATE_KEY: x[:, self.state_dim:]})
        with torch.no_grad():
            action = self.postprocessor(self.policy.select_action(batch))
        return action[0].clamp(-1.0, 1.0).numpy()

    def save(self, folder: str | Path) -> None:
        """LeRobot's own checkpoint layout (config, weights, processors): `from_pretrained` loads it."""
        self.policy.save_pretrained(folder)
        self.preprocessor.save_pretrained(folder)
        self.postprocessor.save_pretrained(folder)


def build_policy(kind: str, dataset: Path):
    """LeRobot's policy and processors for `dataset`, state inputs only, built by LeRobot's factory."""
    from lerobot.datasets import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_policy_config, make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    meta = LeRobotDatasetMetadata(f"local/{dataset.name}", root=dataset)
    features = dataset_to_policy_features(meta.features)
    missing = [k for k in (STATE_KEY, TASK_STATE_KEY, ACTION_KEY) if k not in features]
    if missing or meta.stats is None:
        raise InputError(f"{dataset}: no {', '.join(missing) or 'meta/stats.json'}; "
                         "generate the set with `gvl sim generate --actions`")
    config = make_policy_config(kind, device="cpu", push_to_hub=False, pretrained_backbone_weights=None,
                                input_features={k: features[k] for k in (STATE_KEY, TASK_STATE_KEY)},
                                output_features={ACTION_KEY: features[ACTION_KEY]}, **CPU_ARCHITECTURE[kind])
    policy = make_policy(config, ds_meta=meta)
    preprocessor, postprocessor = make_pre_post_processors(config, dataset_stats=meta.stats)
    return policy, preprocessor, postprocessor


def train_lerobot_policy(kind: str, dataset: str | Path, transitions: Transitions, weights: np.ndarray,
                         settings: TrainSettings, seed: int) -> tuple[LeRobotPolicy, dict[str, float]]:
    """Train LeRobot's `kind` on anchors drawn in proportion to `weights`, with LeRobot's optimiser preset.

    Returns the policy and its loss at the first step and over the last steps.
    """
    import torch

    require_lerobot(kind)
    torch.manual_seed(seed)
    torch.set_num_threads(1)  # a small policy gains little from threads, and two workers share two cores
    policy, preprocessor, postprocessor = build_policy(kind, Path(dataset))
    config = policy.config
    state_dim = config.robot_state_feature.shape[0]
    drop = getattr(config, "drop_n_last_frames", 0)
    anchors = np.where(droppable_tail(transitions.episode_index, drop), 0.0, weights) if drop else weights
    if not anchors.any():
        anchors = weights  # episodes shorter than the dropped tail: keep them rather than train on nothing
    batches = WindowedBatches(transitions, state_dim, {STATE_KEY: config.observation_delta_indices,
                                                        TASK_STATE_KEY: config.observation_delta_indices,
                                                        ACTION_KEY: config.action_delta_indices})
    optimizer_config = config.get_optimizer_preset()
    optimizer = optimizer_config.build(policy.get_optim_params())
    scheduler_config = config.get_scheduler_preset()
    scheduler = scheduler_config.build(optimizer, settings.steps) if scheduler_config is not None else None
    sampler = WeightedFrameSampler(anchors, settings.batch_size, seed)
    losses = []
    policy.train()
    for _ in range(settings.steps):
        loss, _ = policy.forward(preprocessor(batches(sampler.sample())))
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), optimizer_config.grad_clip_norm)
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        losses.append(loss.item())
    policy.eval()
    tail = losses[-LOSS_WINDOW:]
    return (LeRobotPolicy(policy, preprocessor, postprocessor, state_dim),
            {"initial_loss": losses[0], "final_loss": sum(tail) / len(tail) if tail else math.nan})

"""Estimators by name: GVL, its ablations and the paper's baselines share one verb.

Every estimator has `predict(trajectory, examples=()) -> Prediction`, so every
application (ranking, detection, filtering, weights, reports) works on every estimator.
"""
from __future__ import annotations

import importlib
from typing import Any

from gvl.errors import InputError
from gvl.types import Estimator

ESTIMATORS: dict[str, str] = {
    "gvl": "gvl.estimators.gvl:GVL",
    "no-shuffle": "gvl.estimators.gvl:NoShuffleGVL",
    "single-frame": "gvl.estimators.single_frame:SingleFrame",
    "success-vqa": "gvl.estimators.success_vqa:SuccessVQA",
    "success-vqa-cot": "gvl.estimators.success_vqa:SuccessVQACoT",
    "embedding": "gvl.estimators.embedding:EmbeddingValue",
    "topreward": "gvl.estimators.topreward:TOPReward",
}


def estimator_class(name: str) -> type:
    if name not in ESTIMATORS:
        raise InputError(f"unknown estimator {name!r}; known: {', '.join(ESTIMATORS)}")
    module, _, attr = ESTIMATORS[name].partition(":")
    return getattr(importlib.import_module(module), attr)


def make_estimator(name: str, **options: Any) -> Estimator:
    return estimator_class(name)(**options)

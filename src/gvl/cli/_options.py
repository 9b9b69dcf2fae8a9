"""Arguments shared by every command that scores trajectories (predict, score, demo).

One definition of "which model, which estimator, which settings" keeps the commands'
flags identical and builds the estimator the same way everywhere.
"""
from __future__ import annotations

import argparse
from typing import Any

from gvl.errors import InputError
from gvl.types import Estimator

# Estimators that ask a VLM the GVL question and so take GVL's prompt settings.
_GVL_FAMILY = ("gvl", "no-shuffle")
# Estimators that need no model at all.
_OFFLINE = ("embedding",)


def add_estimator_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("model and estimator")
    group.add_argument("--estimator", default="gvl", help="gvl (default), no-shuffle, single-frame, success-vqa, "
                       "success-vqa-cot, embedding, topreward")
    group.add_argument("--model", help="model name: gemini-2.5-flash, gpt-4o, claude-sonnet-4-5, a hub id or path, "
                       "or FAMILY:NAME")
    group.add_argument("--backend", help="openai, gemini, anthropic or transformers (default: from the model name)")
    group.add_argument("--base-url", help="API endpoint (OpenAI-compatible servers, local test servers)")
    group.add_argument("--temperature", type=float, help="sampling temperature (backend default: 0)")
    group.add_argument("--max-tokens", type=int, help="answer length limit")
    group.add_argument("--timeout", type=float, help="seconds per request")
    group.add_argument("--num-frames", type=int, default=30, help="frames sampled per trajectory (paper: 30)")
    group.add_argument("--seed", type=int, default=0, help="seed of the frame shuffles")
    group.add_argument("--no-shuffle", action="store_true", help="frames in time order (the paper's ablation)")
    group.add_argument("--permutations", type=int, default=1,
                       help="independently shuffled queries per trajectory, combined by median (ensemble)")
    group.add_argument("--template", choices=("paper", "json"), default="paper", help="answer format asked for")
    group.add_argument("--image-size", type=int, default=512, help="longest image side sent to the model")
    group.add_argument("--answer-attempts", type=int, default=3,
                       help="asks per query when an answer misses frames, refuses or cannot be read")
    group.add_argument("--no-cache", action="store_true", help="neither read nor write the response cache")


def build_backend(args: argparse.Namespace) -> Any:
    from gvl.backends import make_backend

    if not args.model:
        raise InputError(f"--model is needed for the {args.estimator!r} estimator")
    options = {
        "base_url": args.base_url, "temperature": args.temperature,
        "max_tokens": args.max_tokens, "timeout": args.timeout,
    }
    return make_backend(args.model, args.backend, **{k: v for k, v in options.items() if v is not None})


def build_estimator(args: argparse.Namespace, client: Any = None) -> Estimator:
    """The estimator the arguments name; `client` (a ready `gvl.client.Client`) overrides the backend."""
    from gvl.estimators import make_estimator

    if args.estimator in _OFFLINE:
        return make_estimator(args.estimator, num_frames=args.num_frames)
    backend = client if client is not None else build_backend(args)
    if args.estimator in _GVL_FAMILY:
        return make_estimator(
            "no-shuffle" if args.no_shuffle else args.estimator,
            backend=backend, num_frames=args.num_frames, seed=args.seed, template=args.template,
            image_size=args.image_size, answer_attempts=args.answer_attempts,
            permutations=args.permutations, cache=not args.no_cache,
        )
    return make_estimator(args.estimator, backend=backend, num_frames=args.num_frames, cache=not args.no_cache)

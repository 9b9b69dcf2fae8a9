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
    group.add_argument("--encoder", default="efficientnet-lite0",
                       help="embedding estimator: efficientnet-lite0 (offline), hf:PATH or open_clip:ARCH/CHECKPOINT")
    group.add_argument("--goal-mode", choices=("auto", "image", "text", "last-frame"), default="auto",
                       help="embedding estimator: what the frames are compared with")
    group.add_argument("--prices", help="a JSON price table overriding the packaged one (also $GVL_PRICES)")
    add_local_model_arguments(group)


def add_local_model_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--device", help="local transformers models: cpu, cuda, cuda:1, auto")
    group.add_argument("--dtype", help="local transformers models: bfloat16, float16, float32, auto")
    group.add_argument("--attn-implementation", help="local transformers models: sdpa, flash_attention_2, eager")
    group.add_argument("--batch-size", type=int, help="local transformers models: prompts generated together "
                       "(concurrent episodes are gathered into batches)")


def build_backend(args: argparse.Namespace) -> Any:
    from gvl.backends import make_backend, resolve

    if not args.model:
        raise InputError(f"--model is needed for the {args.estimator!r} estimator")
    options = {
        "base_url": args.base_url, "temperature": args.temperature,
        "max_tokens": args.max_tokens, "timeout": args.timeout,
        "device": args.device, "dtype": args.dtype, "attn_implementation": args.attn_implementation,
        "batch_size": args.batch_size,
    }
    options = {k: v for k, v in options.items() if v is not None}
    if args.estimator == "topreward":  # it reads token log-probabilities, which APIs return only when asked
        from gvl.estimators.topreward import backend_options

        options.update(backend_options(resolve(args.model, args.backend, args.base_url)[0]))
    backend = make_backend(args.model, args.backend, **options)
    if (args.batch_size or 1) > 1 and callable(getattr(backend, "complete_batch", None)):
        from gvl.backends.batching import BatchedBackend

        return BatchedBackend(backend, args.batch_size)
    return backend


def build_client(args: argparse.Namespace, limiter: Any = None) -> Any:
    """The backend the arguments name, behind retries, the response cache, prices and `limiter`."""
    from gvl.cache import ResponseCache
    from gvl.client import Client, RetryPolicy
    from gvl.pricing import PriceTable

    return Client(build_backend(args), cache=None if args.no_cache else ResponseCache.default(),
                  retry=RetryPolicy(), limiter=limiter, prices=PriceTable.load(args.prices))


def build_estimator(args: argparse.Namespace, limiter: Any = None) -> Estimator:
    """The estimator the arguments name; VLM requests share `limiter` (a `gvl.ratelimit.RateLimiter`)."""
    from gvl.estimators import make_estimator

    if args.estimator in _OFFLINE:
        return make_estimator(args.estimator, num_frames=args.num_frames, encoder=args.encoder, goal=args.goal_mode)
    client = build_client(args, limiter)
    if args.estimator in _GVL_FAMILY:
        return make_estimator(
            "no-shuffle" if args.no_shuffle else args.estimator,
            backend=client, num_frames=args.num_frames, seed=args.seed, template=args.template,
            image_size=args.image_size, answer_attempts=args.answer_attempts, permutations=args.permutations,
        )
    return make_estimator(args.estimator, backend=client, num_frames=args.num_frames)

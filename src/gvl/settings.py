"""Typed settings: what to score with, as data, once for the library, the CLI and the workers.

Every estimator has one frozen settings model here, registered by name, holding exactly
the options that estimator takes (a VLM estimator's include its `client`: model, backend
and transport). `make_estimator(settings)` builds the estimator; a settings object
round-trips through JSON (it is `config.json`'s `estimator` part) and through pickle (Ray
workers build their own estimator from it). The CLI derives its flags and choices from
these models (`gvl.cli._options`), so a flag an estimator does not take is refused, never
silently ignored, and a new option added to a model is a new flag everywhere.

Fields carry `identity=False` in their metadata when they do not change the answers
(timeouts, concurrency, the cache): a run directory resumed with other values of those
is accepted; any other difference is refused.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, ClassVar, Iterator, Literal, Mapping, Optional

import pydantic

from gvl.backends import FAMILIES
from gvl.errors import InputError
from gvl.estimators.embedding import GoalMode
from gvl.method.merge import DEFAULT_MIN_COVERAGE
from gvl.method.prompt import Template
from gvl.sources.cameras import CameraLayout
from gvl.types import Estimator

Family = Literal[tuple(FAMILIES)]  # type: ignore[valid-type]
HOSTED = ("openai", "gemini", "anthropic")  # the families whose backends want an API key


def option(default: Any = ..., help: str = "", *, identity: bool = True, **constraints: Any) -> Any:
    """A settings field: its help text is the flag's, `identity` says whether it changes answers."""
    return pydantic.Field(default, description=help, json_schema_extra={"identity": identity}, **constraints)


class Settings(pydantic.BaseModel):
    """Frozen and strict: an unknown key is an error, not a silently ignored typo."""

    model_config = pydantic.ConfigDict(frozen=True, extra="forbid")


def takes_identity(info: pydantic.fields.FieldInfo) -> bool:
    return (info.json_schema_extra or {}).get("identity", True)  # type: ignore[union-attr]


# --------------------------------------------------------------------------- the model behind a VLM


class ClientSettings(Settings):
    """Which model, through which backend, and how requests travel (keys come from the environment)."""

    model: str = option(help="model name: gemini-2.5-flash, gpt-4o, claude-sonnet-4-5, a hub id or path, "
                             "or FAMILY:NAME")
    backend: Optional[Family] = option(None, "backend family (default: from the model name)")
    base_url: Optional[str] = option(None, "API endpoint (OpenAI-compatible servers, local test servers)",
                                     identity=False)
    temperature: Optional[float] = option(None, "sampling temperature (default: 0, set by the backend)", ge=0)
    max_tokens: Optional[int] = option(None, "answer length limit", ge=1)
    timeout: Optional[float] = option(None, "seconds per request", identity=False, gt=0)
    device: Optional[str] = option(None, "local transformers models: cpu, cuda, cuda:1, auto", identity=False)
    dtype: Optional[str] = option(None, "local transformers models: bfloat16, float16, float32, auto")
    attn_implementation: Optional[str] = option(None, "local transformers models: sdpa, flash_attention_2, eager",
                                                identity=False)
    batch_size: Optional[int] = option(None, "local transformers models: prompts generated together "
                                             "(concurrent episodes are gathered into batches)", identity=False, ge=1)
    openai_api: Optional[Literal["chat", "responses"]] = option(
        None, "OpenAI backend: chat completions, or the Responses API (/v1/responses: OpenAI's API for its "
              "reasoning models) (default: chat)")
    cache: bool = option(True, "read and write the response cache", identity=False)
    prices: Optional[str] = option(None, "a JSON price table overriding the packaged one (also $GVL_PRICES)",
                                   identity=False)

    _BACKEND_OPTIONS: ClassVar[tuple[str, ...]] = ("base_url", "temperature", "max_tokens", "timeout", "device",
                                                   "dtype", "attn_implementation", "batch_size")

    def family(self) -> str:
        from gvl.backends import resolve

        return resolve(self.model, self.backend, self.base_url)[0]

    def make_backend(self, *, sending: bool = True, **extra: Any) -> Any:
        """The transport (no cache, no retries); `extra` are an estimator's own needs (log-probabilities).

        `sending=False` (a dry run) builds it without an API key: nothing will be sent.
        """
        from gvl.backends import make_backend

        options = {k: getattr(self, k) for k in self._BACKEND_OPTIONS if getattr(self, k) is not None}
        if not sending and self.family() in HOSTED:
            options["api_key"] = "unused-by-a-dry-run"
        if self.openai_api is not None:
            if self.family() != "openai":
                raise InputError(f"openai_api (--openai-api) is an option of the OpenAI backend; {self.model} is "
                                 f"served by the {self.family()} backend")
            options["api"] = self.openai_api
        backend = make_backend(self.model, self.backend, **{**options, **extra})  # the estimator's needs win
        if (self.batch_size or 1) > 1 and callable(getattr(backend, "complete_batch", None)):
            from gvl.backends.batching import BatchedBackend

            return BatchedBackend(backend, self.batch_size)
        return backend

    def make_client(self, limiter: Any = None, concurrency: Any = None, *, sending: bool = True,
                    **extra: Any) -> Any:
        """The backend behind retries, the response cache, prices, `limiter` (a `gvl.ratelimit.RateLimiter`)
        and `concurrency` (a `gvl.concurrency.ConcurrencyLimit`). `sending=False` (a dry run): no key
        needed and no cache opened, since nothing is asked or kept."""
        from gvl.cache import ResponseCache
        from gvl.client import Client, RetryPolicy
        from gvl.pricing import PriceTable

        return Client(self.make_backend(sending=sending, **extra),
                      cache=ResponseCache.default() if self.cache and sending else None,
                      retry=RetryPolicy(), limiter=limiter, concurrency=concurrency,
                      prices=PriceTable.load(self.prices))


# --------------------------------------------------------------------------- estimators, by name

ESTIMATORS: dict[str, type["EstimatorSettings"]] = {}


def register(cls: type["EstimatorSettings"]) -> type["EstimatorSettings"]:
    """Make `cls` the settings of the estimator its `estimator` field names."""
    ESTIMATORS[cls.model_fields["estimator"].default] = cls
    return cls


class EstimatorSettings(Settings):
    """One estimator's settings; `estimator` names it (and tags it in JSON)."""

    estimator: str
    num_frames: int = option(30, "frames sampled per trajectory (paper: 30)")

    @pydantic.field_validator("num_frames")
    @classmethod
    def _enough_frames(cls, value: int) -> int:
        from gvl.method.sampling import frames_problem

        if frames_problem(value):  # the one frame-count rule, with the message an episode that short gets
            raise ValueError(frames_problem(value))
        return value

    @property
    def name(self) -> str:
        return self.estimator

    def build(self, limiter: Any = None, concurrency: Any = None, *, sending: bool = True) -> Estimator:
        """The estimator; a VLM's requests share `limiter` and `concurrency`; `sending=False` for a
        dry run (no key, no cache)."""
        from gvl.estimators import make_estimator

        return make_estimator(self.estimator, **self.constructor_options())

    def constructor_options(self) -> dict[str, Any]:
        return self.model_dump(exclude={"estimator"})

    def check_dataset(self, dataset: Any) -> None:
        """Refuse, before anything is sent, a dataset this estimator cannot score at all (an
        `EpisodeDataset`); an estimator that can score any dataset accepts every one."""


def answer_attempts(default: int) -> Any:
    return option(default, "asks per query when an answer misses frames, refuses or cannot be read", ge=1)


def template() -> Any:
    return option("paper", "answer format asked for")


class VLMSettings(EstimatorSettings):
    """An estimator that asks a VLM: its client, image size and re-asks after a bad answer."""

    client: ClientSettings
    image_size: Optional[int] = option(512, "longest image side sent to the model", ge=16)
    answer_attempts: int = answer_attempts(2)

    @property
    def model(self) -> str:
        return self.client.model

    def backend_extra(self) -> dict[str, Any]:
        """Backend options this estimator needs beyond the client's (TOPReward: log-probabilities)."""
        return {}

    def build(self, limiter: Any = None, concurrency: Any = None, *, sending: bool = True) -> Estimator:
        from gvl.estimators import make_estimator

        client = self.client.make_client(limiter, concurrency, sending=sending, **self.backend_extra())
        return make_estimator(self.estimator, backend=client, **self.constructor_options())

    def constructor_options(self) -> dict[str, Any]:
        return self.model_dump(exclude={"estimator", "client"})


@register
class GVLSettings(VLMSettings):
    """The paper's estimator: all frames at once, shuffled."""

    estimator: Literal["gvl"] = "gvl"
    seed: int = option(0, "seed of the frame shuffles")
    permutations: int = option(1, "independently shuffled queries per trajectory, combined by median (ensemble)",
                               ge=1)
    template: Template = template()
    answer_attempts: int = answer_attempts(3)  # the paper's estimator re-asks once more
    example: Optional[tuple[str, ...]] = option(
        None, "an in-context example shown before every query, SOURCE[:TASK]: a video, image folder, .npy or one "
              "episode of a dataset (DATASET#episode=12), of any task, robot or human; repeatable")
    min_coverage: float = option(DEFAULT_MIN_COVERAGE, "share of frames that must have a value (over all re-asks) "
                                 "for a VOC to be reported; below it the episode is partial, VOC null, values kept",
                                 ge=0, le=1)

    def constructor_options(self) -> dict[str, Any]:
        """The examples as trajectories (a dataset's own, `--context-episodes`, are drawn per run)."""
        from gvl.sources.examples import load_example

        options = super().constructor_options()
        options["examples"] = [load_example(spec) for spec in options.pop("example") or ()]
        return options


@register
class NoShuffleSettings(GVLSettings):
    """The paper's ablation: GVL with frames in time order."""

    estimator: Literal["no-shuffle"] = "no-shuffle"


@register
class SingleFrameSettings(VLMSettings):
    """The paper's single-frame ablation: one query per frame."""

    estimator: Literal["single-frame"] = "single-frame"
    template: Template = template()


@register
class SuccessVQASettings(VLMSettings):
    """SuccessVQA: one yes/no question about the whole video."""

    estimator: Literal["success-vqa"] = "success-vqa"


@register
class SuccessVQACoTSettings(SuccessVQASettings):
    """SuccessVQA with reasoning before the answer."""

    estimator: Literal["success-vqa-cot"] = "success-vqa-cot"


@register
class TOPRewardSettings(VLMSettings):
    """TOPReward: progress as the model's log-probability that the task is done."""

    estimator: Literal["topreward"] = "topreward"
    num_prefixes: Optional[int] = option(None, "prefixes scored per trajectory (default: one per sampled frame)",
                                         ge=2)
    max_prefix_frames: Optional[int] = option(None, "most frames one prefix shows (evenly spaced)", ge=2)

    def backend_extra(self) -> dict[str, Any]:
        from gvl.estimators.topreward import backend_options

        return backend_options(self.client.family())


@register
class EmbeddingSettings(EstimatorSettings):
    """The embedding-distance baseline: needs no VLM."""

    estimator: Literal["embedding"] = "embedding"
    encoder: str = option("efficientnet-lite0",
                          "efficientnet-lite0 (offline), hf:PATH or open_clip:ARCH/CHECKPOINT")
    goal_mode: GoalMode = option("auto", "what the frames are compared with")

    @property
    def model(self) -> str:
        return self.encoder

    def constructor_options(self) -> dict[str, Any]:
        return {"encoder": self.encoder, "num_frames": self.num_frames, "goal": self.goal_mode}

    def check_dataset(self, dataset: Any) -> None:
        if self.goal_mode == "image" and not dataset.has_goals:
            raise InputError(f"{dataset.source}: goal mode 'image' needs goal images and this dataset has none "
                             "(a manifest gives them in a `goal` column; --goal-mode auto or last-frame need none)")


def estimator_settings_class(name: str) -> type[EstimatorSettings]:
    if name not in ESTIMATORS:
        raise InputError(f"unknown estimator {name!r}; known: {', '.join(ESTIMATORS)}")
    return ESTIMATORS[name]


def option_names(cls: type[EstimatorSettings]) -> Iterator[str]:
    """Every option `cls` takes, flat: its own fields and (for a VLM) its client's."""
    for field in cls.model_fields:
        if field == "client":
            yield from ClientSettings.model_fields
        elif field != "estimator":
            yield field


def estimator_settings(name: str, options: Mapping[str, Any] | None = None,
                       spell: Callable[[str], str] = str) -> EstimatorSettings:
    """Settings of estimator `name` from flat options (client options beside the estimator's).

    An option the estimator does not take is an error naming it (as `spell` writes it: the
    CLI spells `--permutations`), as is a value out of range.
    """
    cls = estimator_settings_class(name)
    options = dict(options or {})
    foreign = [k for k in options if k not in set(option_names(cls))]
    if foreign:
        own = [spell(k) for k in cls.model_fields if k not in ("estimator", "client")]
        client = "; and the model and backend options" if "client" in cls.model_fields else ""
        raise InputError(f"the {name} estimator does not take {', '.join(map(spell, foreign))} "
                         f"(its options: {', '.join(own)}{client})")
    data: dict[str, Any] = {"estimator": name}
    if "client" in cls.model_fields:
        client = {k: options.pop(k) for k in list(options) if k in ClientSettings.model_fields}
        if "model" not in client:
            raise InputError(f"{spell('model')} is needed for the {name!r} estimator")
        data["client"] = client
    return validated(cls, {**data, **options}, spell)


def parse_estimator(data: Mapping[str, Any]) -> EstimatorSettings:
    """Settings from their JSON form (config.json's `estimator`), the class chosen by `estimator`."""
    if not isinstance(data, Mapping) or "estimator" not in data:
        raise InputError(f"estimator settings must be a mapping with an 'estimator' name, got {data!r}")
    return validated(estimator_settings_class(str(data["estimator"])), data)


def validated(cls: type[Settings], data: Mapping[str, Any], spell: Callable[[str], str] = str) -> Any:
    """`cls(**data)`, with pydantic's complaints turned into one line naming each option."""
    try:
        return cls.model_validate(dict(data))
    except pydantic.ValidationError as exc:
        problems = [f"{spell(str(e['loc'][-1])) if e['loc'] else cls.__name__}: {e['msg'].removeprefix('Value error, ')}"
                    for e in exc.errors()]
        raise InputError("; ".join(problems)) from None


def make_estimator(settings: EstimatorSettings | Mapping[str, Any], limiter: Any = None, *,
                   sending: bool = True) -> Estimator:
    """The estimator `settings` describe (a settings object or its JSON form); `sending=False`
    builds one for a dry run, which needs no API key and opens no cache."""
    if not isinstance(settings, EstimatorSettings):
        settings = parse_estimator(settings)
    return settings.build(limiter, sending=sending)


# --------------------------------------------------------------------------- a batch run


class DatasetSettings(Settings):
    """Which episodes, seen how."""

    source: str = option(help="LeRobot dataset folder or hub repo id, .hdf5 file(s), RLDS builder folder, "
                              "or manifest .csv/.jsonl")
    episodes: Optional[str] = option(None, "episode selection: 0:100, 3,7,9 or 0:10,50:60 (default: all)",
                                     identity=False)
    camera: Optional[tuple[str, ...]] = option(None, "camera key (repeat for several, tiled into one image per "
                                                     "time step)")
    camera_layout: CameraLayout = option("row", "several cameras: tiled in a row or grid, or (GVL) shown one after "
                                          "another per frame")
    task: Optional[str] = option(None, "task text for episodes whose source has none")
    reference_goals: bool = option(False, "a `gvl sim generate` set: each episode's goal image is the last frame "
                                          "of another successful expert of its task")
    repo_id: Optional[str] = option(None, "the LeRobot repo id recorded in the score (default: the dataset folder's "
                                          "last two path parts, as under $HF_LEROBOT_HOME)", identity=False)
    context_episodes: int = option(0, "GVL: K other episodes of this dataset shown with their true progress before "
                                      "each query (successful ones when labelled, else --context-from); never the "
                                      "episode itself, its own task first", ge=0)
    context_from: Optional[str] = option(None, "the episodes --context-episodes draws from: 0:5, 3,7,9 (default: "
                                               "those labelled successful)")

    @pydantic.model_validator(mode="after")
    def _context_needs_k(self) -> "DatasetSettings":
        if self.context_from is not None and not self.context_episodes:
            raise InputError("context_from (--context-from) names where --context-episodes K draws examples from: "
                             "set K")
        return self

    @pydantic.field_validator("source", mode="before")
    @classmethod
    def _path_as_text(cls, value: Any) -> Any:
        return str(value) if isinstance(value, Path) else value

    def open(self) -> Any:
        """The `EpisodeDataset`; a `gvl sim generate` folder is read with its success labels."""
        from gvl.sim.generate import MANIFEST
        from gvl.sources.datasets import open_dataset

        cameras = list(self.camera) if self.camera else None
        if (Path(self.source) / MANIFEST).is_file():
            from gvl.sim.dataset import SimDataset

            return SimDataset(self.source, episodes=self.episodes, cameras=cameras, camera_layout=self.camera_layout,
                              reference_goals=self.reference_goals)
        if self.reference_goals:
            raise InputError(f"{self.source}: reference goals need a `gvl sim generate` folder (no {MANIFEST})")
        return open_dataset(self.source, episodes=self.episodes, cameras=cameras, camera_layout=self.camera_layout,
                            task=self.task)


class RunSettings(Settings):
    """How a batch runs; none of it changes an answer."""

    concurrency: int = option(32, "most requests in flight at once; fewer while the server shows overload",
                              identity=False, ge=1)
    fixed_concurrency: bool = option(False, "keep --concurrency requests in flight even when requests time out, "
                                            "fail with 5xx or slow down (default: back off on those and grow back "
                                            "on success, AIMD)", identity=False)
    prefetch: Optional[int] = option(None, "episodes decoded and encoded ahead of the request slots (default: "
                                           "--concurrency; at most concurrency + prefetch episodes are held)",
                                     identity=False, ge=0)
    prepare_in: Literal["auto", "threads", "processes"] = option(
        "auto", "where episodes are decoded, resized and JPEG-encoded: processes (one per core, past the GIL; "
                "a second or two to start), threads (in this process), or auto (processes for a hosted model's "
                "batch of 32 episodes or more on a machine with 4 cores or more, threads otherwise)", identity=False)
    rpm: Optional[float] = option(None, "client-side limit: requests per minute", identity=False, gt=0)
    tpm: Optional[float] = option(None, "client-side limit: tokens per minute", identity=False, gt=0)
    executor: Literal["local", "ray"] = option("local", "local: threads in this process; ray: Ray actors "
                                                        "(see --ray-address)", identity=False)
    ray_address: Optional[str] = option(None, "Ray cluster to join: its head's HOST:PORT (as `ray start --head` "
                                              "prints it), ray://HOST:PORT, or auto (the cluster `ray start` left "
                                              "on this machine, or $RAY_ADDRESS); without it, a private local Ray "
                                              "is started for this run, never an existing cluster (on one machine "
                                              "it costs seconds of start-up and gains nothing over local threads)",
                                        identity=False)
    ray_timeout: float = option(30.0, "seconds to wait for the Ray cluster at --ray-address to accept a "
                                      "connection before failing", identity=False, gt=0)
    ray_workers: Optional[int] = option(None, "Ray actors (default: the cluster's CPUs)", identity=False, ge=1)
    retry_failed: bool = option(False, "when resuming, also redo episodes that ended in an error "
                                       "(not refusals or bad answers)", identity=False)
    max_failed: float = option(0.1, "failed episodes the run may have and still exit 0: below 1 a fraction "
                                    "of the episodes, from 1 on a count", identity=False, ge=0)
    score_name: str = option("gvl", "the per-frame values go to the LeRobot score scores/NAME.parquet: in a local "
                                    "LeRobot dataset's folder, else in the run directory", identity=False)

    @pydantic.field_validator("max_failed")
    @classmethod
    def _fraction_or_count(cls, value: float) -> float:
        if value >= 1 and value != int(value):
            raise ValueError(f"{value:g} is neither a fraction (below 1) nor a whole count of episodes")
        return value


class ScoreSettings(Settings):
    """Everything `gvl score` (and `gvl.score_dataset`) needs; its JSON is the run's config.json."""

    dataset: DatasetSettings
    estimator: pydantic.SerializeAsAny[EstimatorSettings]
    run: RunSettings = RunSettings()

    @pydantic.field_validator("estimator", mode="before")
    @classmethod
    def _by_name(cls, value: Any) -> Any:
        return value if isinstance(value, EstimatorSettings) else parse_estimator(value)

    @pydantic.model_validator(mode="after")
    def _context_needs_gvl(self) -> "ScoreSettings":
        if self.dataset.context_episodes and not isinstance(self.estimator, GVLSettings):
            raise InputError(f"--context-episodes shows in-context examples, which the {self.estimator.name} "
                             f"estimator does not take (gvl and no-shuffle do)")
        return self

    def config(self) -> dict[str, Any]:
        """config.json: plain JSON, no secret (keys come from the environment)."""
        return self.model_dump(mode="json")

    def identity(self) -> tuple[str, ...]:
        """Dotted config.json keys that must match for a run directory to be resumed."""
        return tuple(identity_keys(self))


def identity_keys(settings: Settings, prefix: str = "") -> Iterator[str]:
    for name, info in type(settings).model_fields.items():
        value = getattr(settings, name)
        if isinstance(value, Settings):
            yield from identity_keys(value, f"{prefix}{name}.")
        elif takes_identity(info):
            yield prefix + name


def identity_values(settings: Settings) -> dict[str, Any]:
    """The fields that change answers, nested as in config.json (a score's provenance)."""
    data = settings.model_dump(mode="json")
    values: dict[str, Any] = {}
    for name, info in type(settings).model_fields.items():
        value = getattr(settings, name)
        if isinstance(value, Settings):
            values[name] = identity_values(value)
        elif takes_identity(info):
            values[name] = data[name]
    return values


def estimator_for(settings: EstimatorSettings, run: RunSettings, share: float, *, sending: bool = True) -> Estimator:
    """The estimator behind a client allowed `share` (0-1] of the run's rate limits and concurrency.

    Module-level and fed settings (which pickle), so a Ray worker builds its own.
    """
    from gvl.concurrency import FIRST_BURST, ConcurrencyLimit
    from gvl.ratelimit import RateLimiter

    # Always a limiter, even unlimited: it is what turns one thread's 429 into everyone's slow-down.
    limiter = RateLimiter(run.rpm * share if run.rpm else None, run.tpm * share if run.tpm else None)
    # the first burst is the run's, shared like the ceiling: two Ray actors send 8 each, not 16
    adaptive = None if run.fixed_concurrency else ConcurrencyLimit(max(1, round(run.concurrency * share)),
                                                                   initial=max(1, round(FIRST_BURST * share)))
    return settings.build(limiter, adaptive, sending=sending)

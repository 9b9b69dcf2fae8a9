"""Per-frame values in LeRobot's `lerobot.frame_signals` Parquet format (schema version 1).

LeRobot's reward-weighted training reads frame-aligned signals from a Parquet sidecar:
three non-null int64 key columns (`index`, the frame's global index in the dataset,
`episode_index`, `frame_index`), one column per signal, and schema metadata naming the
format, its version, the provenance of the values and a descriptor per signal
(description, direction, bounds, unit, missing-value policy, comparison scope) plus the
sorted episode selection. We write that contract, and validate it with the rules
LeRobot's reader applies, so a file we hand over is one LeRobot accepts.

Writing is streamed, one episode table at a time (`FrameSignalsWriter`), so a run over
a million episodes never holds them all. `add_signal` lets a later step (AWR weights,
say) add a column to an existing file without knowing how it was made.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gvl.errors import InputError

FORMAT = "lerobot.frame_signals"
SCHEMA_VERSION = 1
RESERVED_COLUMNS = ("index", "episode_index", "frame_index")
_PREFIX = "lerobot.reward_scoring."
FORMAT_KEY = (_PREFIX + "format").encode()
SCHEMA_VERSION_KEY = (_PREFIX + "schema_version").encode()
PROVENANCE_KEY = (_PREFIX + "provenance").encode()
DESCRIPTORS_KEY = (_PREFIX + "descriptors").encode()
EPISODE_INDICES_KEY = (_PREFIX + "episode_indices").encode()
_DIRECTIONS = {"higher", "lower", "none"}
_SCOPES = {"episode", "task", "dataset", "global", "none"}
_MISSING = {"forbidden", "nan"}


@dataclass(frozen=True)
class SignalDescriptor:
    """What a signal means, so a consumer can use it without knowing who made it."""

    description: str
    direction: Literal["higher", "lower", "none"] = "higher"
    bounds: tuple[float, float] | None = None
    unit: str | None = None
    missing_values: Literal["forbidden", "nan"] = "nan"
    comparison_scope: Literal["episode", "task", "dataset", "global", "none"] = "episode"


GVL_PROGRESS = SignalDescriptor(
    description="Task progress (0-1) predicted by a vision-language model with Generative Value Learning, "
                "linearly interpolated between the sampled frames; NaN where the episode got no value.",
    direction="higher", bounds=(0.0, 1.0), missing_values="nan", comparison_scope="episode",
)


# --------------------------------------------------------------------------- pure helpers


def interpolate_to_frames(frame_indices: Sequence[int], values: Sequence[float | None], num_frames: int) -> np.ndarray:
    """Values at sampled frames spread to every frame of the episode (float64, length `num_frames`).

    Linear between known values, held flat before the first and after the last; frames
    with no known value on either side (an episode with no parsed value) stay NaN.
    """
    out = np.full(num_frames, np.nan)
    known = [(int(i), float(v)) for i, v in zip(frame_indices, values)
             if v is not None and not math.isnan(float(v)) and 0 <= int(i) < num_frames]
    if known and num_frames:
        xs, ys = zip(*sorted(known))
        out[:] = np.interp(np.arange(num_frames), xs, ys)
    return out


def episode_table(episode_index: int, index_offset: int, signals: Mapping[str, np.ndarray]) -> pa.Table:
    """The rows of one episode: global index = `index_offset` + frame index."""
    lengths = {len(v) for v in signals.values()}
    if len(lengths) != 1:
        raise ValueError(f"episode {episode_index}: signals differ in length ({sorted(lengths)})")
    n = lengths.pop()
    frames = np.arange(n, dtype=np.int64)
    columns: dict[str, Any] = {
        "index": frames + np.int64(index_offset),
        "episode_index": np.full(n, episode_index, dtype=np.int64),
        "frame_index": frames,
    }
    columns.update({name: np.asarray(signals[name]) for name in sorted(signals)})
    return pa.table(columns)


def _canonical(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def metadata(descriptors: Mapping[str, SignalDescriptor], provenance: Mapping[str, Any],
             episode_indices: Iterable[int]) -> dict[bytes, bytes]:
    """The schema metadata of the format: format, version, provenance, descriptors, selection."""
    for name, descriptor in descriptors.items():
        _check_descriptor(name, descriptor)
    return {
        FORMAT_KEY: FORMAT.encode(),
        SCHEMA_VERSION_KEY: str(SCHEMA_VERSION).encode(),
        PROVENANCE_KEY: _canonical(dict(provenance)),
        DESCRIPTORS_KEY: _canonical({name: asdict(d) for name, d in sorted(descriptors.items())}),
        EPISODE_INDICES_KEY: _canonical(sorted({int(i) for i in episode_indices})),
    }


def _check_descriptor(name: str, d: SignalDescriptor) -> None:
    if not name.strip() or name in RESERVED_COLUMNS:
        raise ValueError(f"signal name {name!r} is empty or reserved")
    if not d.description.strip():
        raise ValueError(f"signal {name!r} needs a description")
    if d.direction not in _DIRECTIONS or d.missing_values not in _MISSING or d.comparison_scope not in _SCOPES:
        raise ValueError(f"signal {name!r}: invalid direction, missing_values or comparison_scope")
    if d.bounds is not None:
        lo, hi = d.bounds
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"signal {name!r}: bounds must be finite and ordered")


# --------------------------------------------------------------------------- writing


class FrameSignalsWriter:
    """Stream episode tables into one file; it appears (atomically renamed) on `close`.

    Episodes must come in increasing `episode_index`, as the format requires. The
    episode selection goes in the schema metadata, which Parquet writes first, so it is
    given up front.
    """

    def __init__(self, path: str | Path, descriptors: Mapping[str, SignalDescriptor],
                 provenance: Mapping[str, Any], episode_indices: Iterable[int], signal_types: Mapping[str, pa.DataType] | None = None):
        self.path = Path(path)
        self.descriptors = dict(descriptors)
        self._tmp = self.path.with_name(f".{self.path.name}.tmp")
        types = {name: (signal_types or {}).get(name, pa.float64()) for name in sorted(self.descriptors)}
        fields = [pa.field(c, pa.int64(), nullable=False) for c in RESERVED_COLUMNS]
        fields += [pa.field(name, t) for name, t in types.items()]
        self.schema = pa.schema(fields, metadata=metadata(self.descriptors, provenance, episode_indices))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = pq.ParquetWriter(self._tmp, self.schema, compression="snappy")
        self._last_episode = -1

    def write_episode(self, table: pa.Table) -> None:
        """One episode's rows, as `episode_table` builds them (one row group per episode)."""
        episode = int(table["episode_index"][0].as_py()) if table.num_rows else None
        if episode is None:
            return
        if episode <= self._last_episode:
            raise ValueError(f"episode {episode} written after episode {self._last_episode}: order by episode_index")
        self._last_episode = episode
        self._writer.write_table(table.select(self.schema.names).cast(self.schema))

    def close(self) -> Path:
        self._writer.close()
        with open(self._tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        self._writer.close()
        self._tmp.unlink(missing_ok=True)


def write_frame_signals(path: str | Path, episodes: Iterable[pa.Table], descriptors: Mapping[str, SignalDescriptor],
                        provenance: Mapping[str, Any], episode_indices: Iterable[int]) -> Path:
    """Write episode tables (increasing `episode_index`) as one validated frame-signals file."""
    writer = FrameSignalsWriter(path, descriptors, provenance, episode_indices)
    try:
        for table in episodes:
            writer.write_episode(table)
    except BaseException:
        writer.abort()
        raise
    return writer.close()


def add_signal(path: str | Path, name: str, values: np.ndarray | pa.Array, descriptor: SignalDescriptor,
               output: str | Path | None = None, provenance: Mapping[str, Any] | None = None) -> Path:
    """Add (or replace) one signal column, row-aligned with the file; writes `output` (default: in place).

    `provenance` entries are merged into the file's provenance under the signal's name.
    """
    table = read_frame_signals(path)
    if len(values) != table.num_rows:
        raise InputError(f"{path}: signal {name!r} has {len(values)} values for {table.num_rows} rows")
    descriptors = decode_descriptors(table.schema)
    descriptors[name] = descriptor
    meta = dict(json.loads(table.schema.metadata[PROVENANCE_KEY]))
    if provenance:
        meta[name] = dict(provenance)
    episodes = json.loads(table.schema.metadata[EPISODE_INDICES_KEY])
    column = pa.array(values) if not isinstance(values, pa.Array) else values
    table = table.drop_columns([name]) if name in table.column_names else table
    table = table.append_column(name, column)
    table = table.select([*RESERVED_COLUMNS, *sorted(descriptors)])
    table = table.replace_schema_metadata(metadata(descriptors, meta, episodes))
    validate_frame_signals(table, source=str(path))
    target = Path(output or path)
    tmp = target.with_name(f".{target.name}.tmp")
    pq.write_table(table, tmp, compression="snappy")
    os.replace(tmp, target)
    return target


# --------------------------------------------------------------------------- reading


def decode_descriptors(schema: pa.Schema) -> dict[str, SignalDescriptor]:
    payload = json.loads((schema.metadata or {})[DESCRIPTORS_KEY])
    return {name: SignalDescriptor(
        description=d["description"], direction=d["direction"],
        bounds=None if d.get("bounds") is None else tuple(d["bounds"]), unit=d.get("unit"),
        missing_values=d["missing_values"], comparison_scope=d.get("comparison_scope", "none"),
    ) for name, d in payload.items()}


def read_frame_signals(path: str | Path) -> pa.Table:
    """A frame-signals file, validated; `InputError` naming the file and the broken rule otherwise."""
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputError(f"{path}: not a readable Parquet file ({exc})") from exc
    validate_frame_signals(table, source=str(path))
    return table


def validate_frame_signals(table: pa.Table, source: str = "frame signals") -> None:
    """Check every rule of the format version 1; raise `InputError` for the first one broken."""
    def fail(message: str) -> None:
        raise InputError(f"{source}: {message}")

    meta = table.schema.metadata or {}
    if meta.get(FORMAT_KEY) != FORMAT.encode():
        fail(f"format is {meta.get(FORMAT_KEY)!r}, not {FORMAT!r}")
    if meta.get(SCHEMA_VERSION_KEY) != str(SCHEMA_VERSION).encode():
        fail(f"schema version is {meta.get(SCHEMA_VERSION_KEY)!r}, not {SCHEMA_VERSION}")
    try:
        descriptors = decode_descriptors(table.schema)
        for name, d in descriptors.items():
            _check_descriptor(name, d)
        provenance = json.loads(meta[PROVENANCE_KEY])
        selection = json.loads(meta[EPISODE_INDICES_KEY])
    except (KeyError, TypeError, ValueError) as exc:
        fail(f"metadata malformed or missing ({exc})")
    if not isinstance(provenance, dict):
        fail("provenance is not a JSON object")
    if not isinstance(selection, list) or selection != sorted(set(selection)) or \
            any(not isinstance(i, int) or isinstance(i, bool) or i < 0 for i in selection):
        fail("episode selection is not a sorted list of unique non-negative integers")
    missing = set(RESERVED_COLUMNS) - set(table.column_names)
    if missing:
        fail(f"missing columns {sorted(missing)}")
    signals = set(table.column_names) - set(RESERVED_COLUMNS)
    if signals != set(descriptors):
        fail(f"signal columns {sorted(signals)} differ from descriptors {sorted(descriptors)}")
    for name in RESERVED_COLUMNS:
        if not pa.types.is_int64(table[name].type) or table[name].null_count:
            fail(f"column {name!r} must be non-null int64")
    index = table["index"].to_numpy()
    episodes = table["episode_index"].to_numpy()
    frames = table["frame_index"].to_numpy()
    if index.size > 1 and np.any(np.diff(index) <= 0):
        fail("global indices are not unique and strictly increasing")
    order = list(dict.fromkeys(episodes.tolist()))
    if order != sorted(order):
        fail("rows are not ordered by episode_index")
    if set(order) - set(selection):
        fail("rows hold episodes outside the recorded episode selection")
    boundaries = np.flatnonzero(np.diff(episodes)) + 1
    for lo, hi in zip(np.r_[0, boundaries], np.r_[boundaries, len(episodes)]):
        f, g = frames[lo:hi], index[lo:hi]
        if np.any(f < 0) or np.any(np.diff(f) <= 0):
            fail(f"frame indices of episode {episodes[lo]} are not non-negative and strictly increasing")
        if np.unique(g - f).size != 1:
            fail(f"global and frame indices of episode {episodes[lo]} disagree")
    for name, d in descriptors.items():
        column = table[name]
        if column.null_count or not (pa.types.is_boolean(column.type) or pa.types.is_integer(column.type)
                                     or pa.types.is_floating(column.type)):
            fail(f"signal {name!r} must be non-null bool, integer or float")
        values = column.to_numpy(zero_copy_only=False)
        if values.dtype.kind == "f":
            if np.isinf(values).any():
                fail(f"signal {name!r} holds infinite values")
            if d.missing_values == "forbidden" and np.isnan(values).any():
                fail(f"signal {name!r} holds NaN but its descriptor forbids missing values")
            values = values[np.isfinite(values)]
        if d.bounds is not None and values.size and (values.min() < d.bounds[0] or values.max() > d.bounds[1]):
            fail(f"signal {name!r} holds values outside its bounds {list(d.bounds)}")

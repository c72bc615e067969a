"""Per-frame components held as numpy data and sent as Arrow columns, one chunk per entity.

An archetype's `from_fields` runs Rerun's Python validators and converters for every field,
and each `rr.log` row costs a wrapper call, a wake-up of Rerun's batcher and its merging into
chunks again. `Columns` holds a few records' rows (float32 positions and vectors, packed
colours, class ids, JPEG blobs, line strips) and sends each entity's as one column per
component, built in a few `pyarrow` calls, through the binding `send_columns` ends in.
The Arrow types are taken from Rerun's own component batches at import, so they are exactly
what Rerun would have built; the recording holds the same rows, column for column
(tests/test_viz.py reads it back). `set_frame_time` sets the thread's time for the `rr.log`
calls that remain (what changes seldom).
"""
from __future__ import annotations

import numpy as np
import pyarrow as pa
import rerun as rr

_C = rr.components
_VEC2 = _C.Vector2DBatch(np.zeros((1, 2), np.float32)).as_arrow_array().type
_VEC3 = _C.Vector3DBatch(np.zeros((1, 3), np.float32)).as_arrow_array().type
_QUAT = _C.RotationQuatBatch(np.array([[0.0, 0.0, 0.0, 1.0]], np.float32)).as_arrow_array().type
_U32 = _C.ColorBatch(np.zeros(1, np.uint32)).as_arrow_array().type
_U16 = _C.ClassIdBatch(np.zeros(1, np.uint16)).as_arrow_array().type
_BYTES = _C.BlobBatch(np.zeros(1, np.uint8)).as_arrow_array().type
_F32 = _C.RadiusBatch(np.zeros(1, np.float32)).as_arrow_array().type
_STRIPS3 = _C.LineStrip3DBatch([np.zeros((2, 3), np.float32)]).as_arrow_array().type


try:
    from rerun_bindings import set_time_duration_nanos as _set_duration, set_time_sequence as _set_sequence
except ImportError:
    _set_duration = _set_sequence = None


def set_frame_time(stream, frame: int, t_s: float) -> None:
    """`set_time("frame", sequence=frame)` and `set_time("capture_time", duration=t_s)` on this
    thread, without the wrappers' argument checks; nanoseconds rounded as `set_time` rounds."""
    native = getattr(stream, "to_native", None)
    if _set_sequence is None or native is None:
        stream.set_time("frame", sequence=frame)
        stream.set_time("capture_time", duration=t_s)
        return
    rec = native()
    _set_sequence("frame", frame, recording=rec)
    _set_duration("capture_time", round(1e9 * t_s), recording=rec)


try:                                   # the calls `rr.log` and `rr.send_columns` end in (rerun-sdk 0.41)
    from rerun_bindings import log_arrow_msg as _log_arrow_msg, send_arrow_chunk as _send_arrow_chunk
except ImportError:                    # another SDK: the public path
    _log_arrow_msg = _send_arrow_chunk = None


def _offsets(counts) -> pa.Array:
    out = np.zeros(len(counts) + 1, np.int32)
    np.cumsum(counts, out=out[1:])
    return pa.array(out)


def _floats(width: int):
    """Normalise one row of (N, width) values to flat float32, checking its shape."""
    def norm(values) -> np.ndarray:
        flat = np.asarray(values, np.float32).reshape(-1)
        if flat.size % width:
            raise ValueError(f"expected rows of {width} values, got {flat.size} values")
        return flat
    return norm


def _fixed_rows(width: int, arrow_type):
    def build(rows) -> tuple[pa.Array, list[int]]:
        values = np.concatenate(rows) if rows else np.zeros(0, np.float32)
        return pa.FixedSizeListArray.from_arrays(pa.array(values), type=arrow_type), [r.size // width for r in rows]
    return build


def _flat_rows(arrow_type):
    def build(rows) -> tuple[pa.Array, list[int]]:
        return pa.array(np.concatenate(rows), type=arrow_type), [len(r) for r in rows]
    return build


def _bytes(data) -> np.ndarray:
    return np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray)) else \
        np.asarray(data, np.uint8).reshape(-1)


def _blob_rows(rows) -> tuple[pa.Array, list[int]]:
    values = pa.array(np.concatenate(rows))
    return pa.ListArray.from_arrays(_offsets([len(r) for r in rows]), values, type=_BYTES), [1] * len(rows)


def _strips(strips) -> list[np.ndarray]:
    return [_floats(3)(st) for st in strips]


def _strips3_rows(rows) -> tuple[pa.Array, list[int]]:
    strips = [st for row in rows for st in row]
    points, counts = _fixed_rows(3, _STRIPS3.value_type)(strips)
    return pa.ListArray.from_arrays(_offsets(counts), points, type=_STRIPS3), [len(row) for row in rows]


# Each kind of component: (one row's data -> its normalised numpy form, checked when the row is
# added; the rows held -> (instances, instance count per row), built when they are sent).
_KINDS = {
    "vec2": (_floats(2), _fixed_rows(2, _VEC2)),        # (N, 2) positions or vectors
    "vec3": (_floats(3), _fixed_rows(3, _VEC3)),        # (N, 3) positions, vectors, translations
    "quat": (_floats(4), _fixed_rows(4, _QUAT)),        # (N, 4) quaternions x, y, z, w
    "rgba": (lambda v: np.asarray(v, np.uint32).reshape(-1), _flat_rows(_U32)),   # packed 0xRRGGBBAA
    "class_ids": (lambda v: np.asarray(v, np.uint16).reshape(-1), _flat_rows(_U16)),
    "floats": (lambda v: np.asarray(v, np.float32).reshape(-1), _flat_rows(_F32)),  # radii
    "blob": (_bytes, _blob_rows),                       # one byte buffer (a JPEG, an image's pixels)
    "strips3": (_strips, _strips3_rows),                # a list of (K, 3) line strips
}


class _Ready:
    """A `ComponentBatchLike` over an Arrow array already built."""
    __slots__ = ("_array",)

    def __init__(self, array: pa.Array):
        self._array = array

    def as_arrow_array(self) -> pa.Array:
        return self._array


class _Described:
    """A column already in Arrow, with its descriptor (a `ComponentColumn` for send_columns)."""
    __slots__ = ("_descriptor", "_array")

    def __init__(self, descriptor, array: pa.Array):
        self._descriptor, self._array = descriptor, array

    def component_descriptor(self):
        return self._descriptor

    def as_arrow_array(self) -> pa.Array:
        return self._array


class Columns:
    """The rows of a few records, held as numpy data and sent as one chunk per entity (`send`).

    Each record's rows used to go out as they were built: per row, a few pyarrow calls, one
    `rr.log` and a wake-up of Rerun's batcher, which then merged them into chunks again on its
    0.2 s tick. Held for a group of records (`VizObserver`, `viz.group_s`), an entity's rows
    become one column per component, built in one pyarrow call each, and one chunk that goes to
    the sinks at once (`send_columns`: the batcher passes chunks through). The viewer gets the
    same rows: each at its record's `frame` and `capture_time`, with the `log_time` of its
    record, the same components and instances (tests/test_viz.py reads them back)."""

    def __init__(self):
        self._pending: dict[tuple, tuple[list, list, list, list]] = {}

    def __len__(self) -> int:
        """Rows held, all entities."""
        return sum(len(v[0]) for v in self._pending.values())

    def add(self, entity_path: str, frame: int, t_ns: int, log_ns: int, *components) -> None:
        """One row of `entity_path` at (frame, capture time t_ns, log time log_ns); each
        component a (descriptor, kind of `_KINDS`, data) triple."""
        key = (entity_path, tuple((d, k) for d, k, _ in components))
        normalised = [_KINDS[k][0](data) for _, k, data in components]    # bad data fails here, alone
        rows = self._pending.get(key)
        if rows is None:
            rows = self._pending[key] = ([], [], [], [[] for _ in components])
        rows[0].append(frame)
        rows[1].append(t_ns)
        rows[2].append(log_ns)
        for held, data in zip(rows[3], normalised):
            held.append(data)

    def clear(self) -> None:
        self._pending = {}

    def send_as_rows(self, stream) -> None:
        """The rows of one record, each as an `rr.log` row at the thread's time (`set_time`, which
        must be that record's): through Rerun's batcher, which merges them into chunks. Cheaper
        than a chunk per entity and record when records are not held in groups."""
        pending, self._pending = self._pending, {}
        native = getattr(stream, "to_native", None)
        for (path, kinds), (frames, _, _, data) in pending.items():
            if len(frames) != 1:
                raise ValueError(f"{path}: {len(frames)} rows held, send_as_rows sends one")
            arrays = {descriptor: _KINDS[kind][1](rows)[0] for (descriptor, kind), rows in zip(kinds, data)}
            if _log_arrow_msg is None or native is None:      # another SDK, or a test's stand-in
                stream.log(path, [rr.DescribedComponentBatch(_Ready(a), d) for d, a in arrays.items()])
                continue
            _log_arrow_msg(path, components=arrays, static_=False, recording=native())

    def send(self, stream) -> None:
        """One chunk per entity (and set of components), rows in the order they were added."""
        pending, self._pending = self._pending, {}
        native = getattr(stream, "to_native", None)
        for (path, kinds), (frames, times_ns, log_ns, data) in pending.items():
            columns = []
            for (descriptor, kind), rows in zip(kinds, data):
                instances, counts = _KINDS[kind][1](rows)
                columns.append(_Described(descriptor, pa.ListArray.from_arrays(_offsets(counts), instances)))
            timelines = {"frame": pa.array(frames, pa.int64()),
                         "capture_time": pa.array(times_ns, pa.duration("ns")),
                         "log_time": pa.array(log_ns, pa.timestamp("ns"))}
            if _send_arrow_chunk is None or native is None:     # another SDK, or a test's stand-in
                stream.send_columns(path, indexes=[
                    rr.TimeColumn("frame", sequence=np.asarray(frames, np.int64)),
                    rr.TimeColumn("capture_time", duration=np.asarray(times_ns, "timedelta64[ns]")),
                    rr.TimeColumn("log_time", timestamp=np.asarray(log_ns, "datetime64[ns]"))], columns=columns)
                continue
            _send_arrow_chunk(path, timelines=timelines,
                              components={c.component_descriptor(): c.as_arrow_array() for c in columns},
                              recording=native())

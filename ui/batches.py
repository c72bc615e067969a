"""Per-frame components built straight as Arrow arrays, for `rr.log(path, [batch, ...])`.

An archetype's `from_fields` runs Rerun's Python validators and converters for every field;
the per-frame ones here (float32 positions and vectors, packed colours, class ids, a JPEG blob)
are built in one zero-copy `pyarrow` call each and handed to `rr.log` as the public
`DescribedComponentBatch` (a descriptor and any object with `as_arrow_array()`): about 25 us
a call instead of 45 us (rerun-sdk 0.41, measured). The Arrow types are taken from Rerun's own
component batches at import, so they are exactly what Rerun would have built; the recording
is the same, column for column (tests/test_viz.py reads it back).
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


class _Ready:
    """A `ComponentBatchLike` over an Arrow array already built."""
    __slots__ = ("_array",)

    def __init__(self, array: pa.Array):
        self._array = array

    def as_arrow_array(self) -> pa.Array:
        return self._array


def _fixed(values, width: int, arrow_type) -> pa.Array:
    flat = np.ascontiguousarray(values, np.float32).reshape(-1)
    if flat.size % width:
        raise ValueError(f"expected rows of {width} values, got {flat.size} values")
    return pa.FixedSizeListArray.from_arrays(pa.array(flat), type=arrow_type)


def vec2(descriptor, xy) -> rr.DescribedComponentBatch:
    """(N, 2) positions or vectors as float32."""
    return rr.DescribedComponentBatch(_Ready(_fixed(xy, 2, _VEC2)), descriptor)


def vec3(descriptor, xyz) -> rr.DescribedComponentBatch:
    """(N, 3) positions, vectors or translations as float32."""
    return rr.DescribedComponentBatch(_Ready(_fixed(xyz, 3, _VEC3)), descriptor)


def quat(descriptor, xyzw) -> rr.DescribedComponentBatch:
    """(N, 4) rotation quaternions x, y, z, w as float32."""
    return rr.DescribedComponentBatch(_Ready(_fixed(xyzw, 4, _QUAT)), descriptor)


def rgba(descriptor, packed) -> rr.DescribedComponentBatch:
    """(N,) colours packed 0xRRGGBBAA (`overlays.pack_rgba`)."""
    return rr.DescribedComponentBatch(_Ready(pa.array(np.asarray(packed, np.uint32).reshape(-1), type=_U32)),
                                      descriptor)


def class_ids(descriptor, ids) -> rr.DescribedComponentBatch:
    """(N,) class ids (annotation-context classes)."""
    return rr.DescribedComponentBatch(_Ready(pa.array(np.asarray(ids, np.uint16).reshape(-1), type=_U16)),
                                      descriptor)


def floats(descriptor, values) -> rr.DescribedComponentBatch:
    """(N,) float32 values (radii)."""
    return rr.DescribedComponentBatch(_Ready(pa.array(np.asarray(values, np.float32).reshape(-1), type=_F32)),
                                      descriptor)


def strips3(descriptor, strips) -> rr.DescribedComponentBatch:
    """Line strips, each (K, 3), as one list of float32 points per strip."""
    lengths = [len(st) for st in strips]
    offsets = np.zeros(len(strips) + 1, np.int32)
    np.cumsum(lengths, out=offsets[1:])
    points = np.concatenate([np.asarray(st, np.float32).reshape(-1, 3) for st in strips]) if strips else \
        np.zeros((0, 3), np.float32)
    values = _fixed(points, 3, _STRIPS3.value_type)
    return rr.DescribedComponentBatch(_Ready(pa.ListArray.from_arrays(pa.array(offsets), values, type=_STRIPS3)),
                                      descriptor)


def blob(descriptor, data) -> rr.DescribedComponentBatch:
    """One byte buffer (an encoded image, an image's pixels) as a batch of one."""
    flat = np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray)) else np.asarray(data, np.uint8)
    values = pa.array(flat.reshape(-1))
    return rr.DescribedComponentBatch(
        _Ready(pa.ListArray.from_arrays(pa.array([0, len(values)], pa.int32()), values, type=_BYTES)), descriptor)


try:                                   # the call `rr.log` ends in (rerun-sdk 0.41), without its wrappers
    from rerun_bindings import log_arrow_msg as _log_arrow_msg
except ImportError:                    # another SDK: the public path
    _log_arrow_msg = None


def log(stream, entity_path: str, *batches: rr.DescribedComponentBatch) -> None:
    """`stream.log(entity_path, batches)` for batches of this module, minus the ~15 us a call of
    Rerun's Python wrappers (exception context, re-validation of what is already Arrow). The
    row is the same: the stream's timelines (`set_time`, `log_time`) are added natively."""
    native = getattr(stream, "to_native", None)
    if _log_arrow_msg is None or native is None:
        stream.log(entity_path, list(batches))
        return
    _log_arrow_msg(entity_path, components={b.component_descriptor(): b.as_arrow_array() for b in batches},
                   static_=False, recording=native())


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


class Rows:
    """A frame's rows, held until all are built and then sent back to back (`send`).

    Each row handed to the SDK wakes its batcher thread when it sleeps (a futex syscall in the
    caller and a wake-up of that thread: about as much CPU as building the row). Rows sent within
    a few microseconds of each other find it still awake, so a frame costs about one wake-up
    instead of one per row. The rows and their times are the same (the thread's time is set
    once a frame, before any row)."""

    def __init__(self):
        self._rows: list[tuple[str, tuple]] = []

    def add(self, entity_path: str, *batches: rr.DescribedComponentBatch) -> None:
        self._rows.append((entity_path, batches))

    def clear(self) -> None:
        self._rows = []

    def send(self, stream) -> None:
        rows, self._rows = self._rows, []
        for path, batches in rows:
            log(stream, path, *batches)

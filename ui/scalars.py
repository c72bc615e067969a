"""The plots' samples, sent in columns: `ScalarColumns` gathers every scalar of a few frames and
sends each series as one `send_columns` chunk.

One `rr.log` per series per frame is ~6 Python-wrapper calls and batcher rows a frame for the
plots alone; a column of N frames is one call per series every N frames. The viewer still gets
every sample, each on its own `frame` and `capture_time` (exactly as `rr.log` would place it),
at most `batch_s` of capture time late (`viz.plot_batch_s`: the plots stay live). `flush()` sends
what is held; the logger calls it at finish, so nothing is lost when a run ends or is stopped.
"""
from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import rerun as rr

try:                                   # the call `rr.send_columns` ends in (rerun-sdk 0.41)
    from rerun_bindings import send_arrow_chunk as _send_arrow_chunk
except ImportError:                    # another SDK: the public path
    _send_arrow_chunk = None

_SCALARS = rr.Scalars.descriptor_scalars()
_SCALARS_COLUMN = next(iter(rr.Scalars.columns(scalars=np.zeros(1)))).as_arrow_array().type


class _Column:
    """A `ComponentColumn`-like column already in Arrow (one list of scalars per row)."""
    __slots__ = ("_array",)

    def __init__(self, array: pa.Array):
        self._array = array

    def component_descriptor(self):
        return _SCALARS

    def as_arrow_array(self) -> pa.Array:
        return self._array


class ScalarColumns:
    """Pending samples per entity path: frame, capture time [ns, rounded as `set_time` does],
    and the row's scalars (one value, or one per series of a multi-series entity such as the
    latency)."""

    def __init__(self, batch_s: float, max_rows: int = 256):
        self.batch_s = float(batch_s)
        self.max_rows = int(max_rows)      # a bound on what is held when capture time stands still
        self._rows: dict[str, tuple[list, list, list]] = {}
        self._t0_s: float | None = None
        self._n = 0

    def __len__(self) -> int:
        """Rows held, all series."""
        return self._n

    def add(self, path: str, frame: int, t_s: float, values) -> None:
        """One sample row of `path` at (frame, t_s); `values` a float or a 1-D array."""
        frames, times_ns, vals = self._rows.setdefault(path, ([], [], []))
        frames.append(int(frame))
        times_ns.append(round(1e9 * float(t_s)))
        vals.append(values)
        self._n += 1
        if self._t0_s is None:
            self._t0_s = float(t_s)

    def due(self, t_s: float) -> bool:
        """Whether the held rows span `batch_s` of capture time (or the row bound): send them."""
        if self._t0_s is None:
            return False
        return (self._n >= self.max_rows or not math.isfinite(t_s)
                or abs(float(t_s) - self._t0_s) >= self.batch_s)

    def flush(self, stream) -> None:
        """Send every held row, one `send_columns` per entity path, and forget them. The columns
        are built in Arrow here (Rerun's converters take ~0.3 ms a series, element by element),
        the time columns once for the series sampled at the same frames (most of them)."""
        rows, self._rows, self._t0_s, self._n = self._rows, {}, None, 0
        native = getattr(stream, "to_native", None)
        indexes: dict[tuple, dict] = {}
        for path, (frames, times_ns, vals) in rows.items():
            if all(isinstance(v, float) for v in vals):
                values = np.array(vals, np.float64)
                offsets = np.arange(len(vals) + 1, dtype=np.int32)
            else:
                arrays = [np.atleast_1d(np.asarray(v, np.float64)) for v in vals]
                values = np.concatenate(arrays)
                offsets = np.zeros(len(arrays) + 1, np.int32)
                np.cumsum([len(a) for a in arrays], out=offsets[1:])
            column = pa.ListArray.from_arrays(pa.array(offsets), pa.array(values), type=_SCALARS_COLUMN)
            if _send_arrow_chunk is None or native is None:     # another SDK, or a test's stand-in
                stream.send_columns(path, indexes=[
                    rr.TimeColumn("frame", sequence=np.array(frames, np.int64)),
                    rr.TimeColumn("capture_time", duration=np.array(times_ns, "timedelta64[ns]"))],
                    columns=[_Column(column)])
                continue
            key = (*frames, *times_ns)
            timelines = indexes.get(key)
            if timelines is None:
                timelines = indexes[key] = {"frame": pa.array(frames, pa.int64()),
                                            "capture_time": pa.array(times_ns, pa.duration("ns"))}
            _send_arrow_chunk(path, timelines=timelines, components={_SCALARS: column}, recording=native())

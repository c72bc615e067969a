"""The flight's camera video: every frame as the camera delivered it, as an MJPG AVI that
survives a crash (`camera.avi`), plus the frames' own stamps (`camera_frames.csv`).

`VideoLog.frame(frame)` (on the loop's thread) only appends to a bounded queue; a worker
thread (`nice` lower in priority, like the viewer's) encodes each frame as JPEG
(`cv2.imencode`) and appends it to the file. A full queue drops its oldest frame and counts it
(`dropped`): the loop never waits for the disk.

Size. A frame with sensor noise over a fine texture is expensive: measured on simulated 720x480
frames (noise σ 3) at quality 75, 46 KiB over the home arena's floor but 78 KiB over gravel
(143 MB/min at 30 Hz, the whole folder's budget alone). So the quality adapts to a byte budget
per frame (`log.video_max_kib_per_frame`): it starts at `log.video_jpeg_quality` (the most it
uses), drops 5 after a frame over the budget, climbs 1 after one under 85 % of it, never below
`log.video_min_jpeg_quality`. The quality of each frame is in camera_frames.csv.

Why our own AVI writer instead of cv2.VideoWriter: measured here (OpenCV 5.1, `kill -9` after
100 frames), the FFmpeg backend buffers (6 of 100 frames lost) and ignores the quality setting;
OpenCV's own MJPEG writer ignored `VIDEOWRITER_PROP_QUALITY` too (~100 KiB a frame) and its
reader refuses a file without an index. `MjpegAvi` writes a plain RIFF AVI (one MJPG stream):
each frame's chunk goes to the file with one `os.write` (on disk as soon as written: a killed
process loses at most the frame being written), and every `patch_period_s` the header's sizes
and frame counts are rewritten in place (`os.pwrite`), so a killed recording is a valid AVI up
to its last patch and FFmpeg (what `cv2.VideoCapture` uses for files) reads the frames after it
too. `close()` appends the `idx1` index. Readable by `groundstation replay --camera file:...`.
"""
from __future__ import annotations

import collections
import os
import struct
import threading
import time
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

AVIF_HASINDEX = 0x10
AVIIF_KEYFRAME = 0x10
_MOVI_FOURCC_AT = 12 + 8 + 4 + (8 + 56) + (8 + 4 + (8 + 56) + (8 + 40)) + 8   # file offset of "movi"


def _chunk(fourcc: bytes, payload: bytes) -> bytes:
    pad = b"\0" if len(payload) % 2 else b""
    return fourcc + struct.pack("<I", len(payload)) + payload + pad


class MjpegAvi:
    """A RIFF AVI with one MJPG video stream, written frame by frame (module docstring)."""

    def __init__(self, path: str | Path, width_px: int, height_px: int, rate_hz: float):
        self.path = Path(path)
        self.width_px, self.height_px, self.rate_hz = int(width_px), int(height_px), float(rate_hz)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._index: list[tuple[int, int]] = []        # (offset from "movi", length) per frame
        self._size = 0                                # bytes in the file
        self._max_chunk = 0
        self._closed = False
        os.write(self._fd, self._header(0, 0))
        self._size = _MOVI_FOURCC_AT + 4
        assert os.lseek(self._fd, 0, os.SEEK_CUR) == self._size

    @property
    def frames(self) -> int:
        return len(self._index)

    def _header(self, frames: int, movi_bytes: int) -> bytes:
        w, h = self.width_px, self.height_px
        us = int(round(1e6 / self.rate_hz))
        scale, rate = 1000, int(round(self.rate_hz * 1000))
        avih = struct.pack("<10I4I", us, 0, 0, AVIF_HASINDEX, frames, 0, 1, self._max_chunk, w, h, 0, 0, 0, 0)
        strh = struct.pack("<4s4sIHHIIIIIIIIhhhh", b"vids", b"MJPG", 0, 0, 0, 0, scale, rate, 0, frames,
                           self._max_chunk, 0xFFFFFFFF, 0, 0, 0, w, h)
        strf = struct.pack("<IiiHH4sIiiII", 40, w, h, 1, 24, b"MJPG", w * h * 3, 0, 0, 0, 0)
        strl = b"LIST" + struct.pack("<I", 4 + 8 + 56 + 8 + 40) + b"strl" + _chunk(b"strh", strh) + _chunk(b"strf", strf)
        hdrl = b"LIST" + struct.pack("<I", 4 + 8 + 56 + len(strl)) + b"hdrl" + _chunk(b"avih", avih) + strl
        riff_size = 4 + len(hdrl) + 8 + 4 + movi_bytes + (8 + 16 * frames if self._closed else 0)
        return b"RIFF" + struct.pack("<I", riff_size) + b"AVI " + hdrl + b"LIST" + struct.pack(
            "<I", 4 + movi_bytes) + b"movi"

    def write_jpeg(self, jpeg: bytes) -> None:
        data = _chunk(b"00dc", jpeg)
        os.write(self._fd, data)
        self._index.append((self._size - _MOVI_FOURCC_AT, len(jpeg)))
        self._size += len(data)
        self._max_chunk = max(self._max_chunk, len(jpeg))

    def patch(self) -> None:
        """Rewrite the header's sizes and counts for what is in the file now."""
        os.pwrite(self._fd, self._header(self.frames, self._size - _MOVI_FOURCC_AT - 4), 0)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        idx = b"".join(struct.pack("<4sIII", b"00dc", AVIIF_KEYFRAME, off, n) for off, n in self._index)
        os.write(self._fd, _chunk(b"idx1", idx))
        self.patch()
        os.close(self._fd)


class VideoLog:
    """Bounded queue + worker thread writing `camera.avi` and `camera_frames.csv` (module docstring).
    The AVI is opened at the first frame (its size is the delivered frames')."""

    def __init__(self, folder: str | Path, rate_hz: float, jpeg_quality: int = 75, queue_size: int = 60,
                 patch_period_s: float = 0.5, max_bytes_per_frame: int = 44 * 1024, min_jpeg_quality: int = 40,
                 nice: int = 0, clock: Callable[[], float] = time.monotonic):
        self.folder = Path(folder)
        self.nice = int(nice)
        self.rate_hz, self.patch_period_s = rate_hz, patch_period_s
        self.max_quality, self.min_quality = int(jpeg_quality), min(int(min_jpeg_quality), int(jpeg_quality))
        self.quality = self.max_quality
        self.max_bytes_per_frame = int(max_bytes_per_frame)
        self.clock = clock
        self._q: collections.deque = collections.deque(maxlen=queue_size)
        self._cv = threading.Condition()
        self._stop = False
        self.received = self.written = self.dropped = 0
        self.bytes = 0
        self.error: str | None = None
        self.avi: MjpegAvi | None = None
        self._index_fd: int | None = None
        self._thread = threading.Thread(target=self._run, name="VideoLog", daemon=True)
        self._thread.start()

    def frame(self, frame) -> None:
        """Queue one delivered frame (an interfaces.Frame); never blocks."""
        with self._cv:
            if self._stop:
                return
            self.received += 1
            if len(self._q) == self._q.maxlen:
                self.dropped += 1
            self._q.append(frame)
            self._cv.notify()

    def _open(self, image: np.ndarray) -> None:
        h, w = image.shape[:2]
        self.avi = MjpegAvi(self.folder / "camera.avi", w, h, self.rate_hz)
        self._index_fd = os.open(self.folder / "camera_frames.csv", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.write(self._index_fd, b"index,seq,t_s,jpeg_quality\n")

    def _run(self) -> None:
        if self.nice > 0:                       # Linux: per thread; the loop keeps the CPU first
            try:
                tid = threading.get_native_id()
                os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + self.nice))
            except (AttributeError, OSError):
                pass
        last_patch = self.clock()
        lines: list[str] = []
        while True:
            with self._cv:
                if not self._q and not self._stop:
                    self._cv.wait(self.patch_period_s)
                batch = list(self._q)
                self._q.clear()
                stop = self._stop
            try:
                for f in batch:
                    if self.avi is None:
                        self._open(f.image)
                    q = self.quality
                    ok, jpg = cv2.imencode(".jpg", f.image, [cv2.IMWRITE_JPEG_QUALITY, q])
                    if not ok:
                        continue
                    lines.append(f"{self.avi.frames},{f.seq},{f.t_s:.6f},{q}\n")
                    self.avi.write_jpeg(jpg.tobytes())
                    self.written += 1
                    self.bytes += len(jpg)
                    self._adapt(len(jpg))
                if self.avi is not None and (stop or self.clock() - last_patch >= self.patch_period_s):
                    self.avi.patch()
                    if lines:
                        os.write(self._index_fd, "".join(lines).encode())
                        lines = []
                    last_patch = self.clock()
            except Exception as exc:              # a full disk must not take the flight down
                if self.error is None:
                    self.error = f"{type(exc).__name__}: {exc}"
            if stop:
                break
        try:
            if self.avi is not None:
                self.avi.close()
            if self._index_fd is not None:
                os.close(self._index_fd)
        except Exception as exc:
            self.error = self.error or f"{type(exc).__name__}: {exc}"

    def _adapt(self, size: int) -> None:
        """The next frame's quality, from this one's size (module docstring)."""
        if size > self.max_bytes_per_frame:
            self.quality = max(self.min_quality, self.quality - 5)
        elif size < 0.85 * self.max_bytes_per_frame:
            self.quality = min(self.max_quality, self.quality + 1)

    def close(self, timeout_s: float = 5.0) -> None:
        """Write what is queued, the index, and close the files."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout_s)

    def stats(self) -> dict:
        return {"frames": self.written, "dropped": self.dropped, "megabytes": round(self.bytes / 1e6, 2),
                "jpeg_quality_last": self.quality, "error": self.error}

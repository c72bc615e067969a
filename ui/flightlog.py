"""The flight log: one folder per flight that keeps what happened even when the process is killed.

    logs/<UTC date-time>_<mission name>/
      config.yaml        the effective configuration    } written before anything connects
      mission.yaml       a copy of the mission file     }
      telemetry.csv      one row per control step, appended as the flight goes
      events.jsonl       one JSON object per event or state change: t_s, wall_time, state, event, detail
      camera.avi         every frame as the camera delivered it (MJPG), camera_frames.csv its stamps
                         (ui/videolog.py)
      flight.rrd         the Rerun recording (ui/observer.py)
      summary.json       at the end (a killed flight has none: `read_log` then sums up the events)
      sim_truth.csv      mock mode: the simulated vehicle itself (groundstation/cli/_flight.py)

Why here (ui/): the writer only observes. The flight runner hands it plain rows and events
(dicts of numbers and strings, `groundstation.flight.FlightRecorder`), the camera tee hands it
frames; nothing in the loop ever reads back from it, like the Rerun recording next to it. It does
file I/O, which the pure core must not.

Never blocking the loop: `step()` and `event()` only append to a deque under a short lock; a
worker thread writes. Events are written as soon as the worker wakes (it is woken per event),
rows every `flush_period_s`; each write is one `os.write` of whole lines and is followed by an
`fsync`, so a `kill -9` (or a power cut) loses at most the rows of the last `flush_period_s` and
no file holds half a line. Times: `t_s` is seconds since the log was opened (monotonic),
`wall_time` the UTC epoch seconds at the same instant.
"""
from __future__ import annotations

import collections
import csv
import json
import math
import os
import re
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

MAX_PENDING = 100_000          # rows/events held if the disk stalls (about an hour of rows); older ones are dropped
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")


def folder_name(mission_name: str, when: datetime | None = None) -> str:
    """`<UTC date-time>_<mission name>`, e.g. 20261215T081412Z_arena_home (safe characters only)."""
    when = when or datetime.now(timezone.utc)
    name = _SAFE_NAME.sub("-", mission_name).strip("-.")[:60] or "mission"
    return f"{when.astimezone(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}_{name}"


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        return f"{v:.6g}" if abs(v) < 1e5 else f"{v:.3f}"
    return str(v).replace(",", ";").replace("\n", " ")


class FlightLog:
    """Writer of one flight's folder (module docstring). `FlightLog.create(parent, name)`."""

    def __init__(self, folder: str | Path, *, flush_period_s: float = 0.5, fsync: bool = True,
                 clock: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time):
        self.folder = Path(folder)
        self.flush_period_s, self.fsync = float(flush_period_s), bool(fsync)
        self.clock = clock
        self.t0, self.wall0 = clock(), wall()
        self.state = ""
        self.rows = self.events = self.dropped = 0
        self.event_counts: dict[str, int] = {}
        self.error: str | None = None
        self._fields: list[str] | None = None
        self._rows: collections.deque = collections.deque()
        self._events: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self._stop = False
        self._tel = os.open(self.folder / "telemetry.csv", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._ev = os.open(self.folder / "events.jsonl", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._thread = threading.Thread(target=self._run, name="FlightLog", daemon=True)
        self._thread.start()

    @classmethod
    def create(cls, parent: str | Path, mission_name: str, **kw) -> "FlightLog":
        """A new folder under `parent` (made if missing; `-2`, `-3`, ... if the name is taken)."""
        parent = Path(parent)
        base = folder_name(mission_name)
        for k in range(1, 100):
            folder = parent / (base if k == 1 else f"{base}-{k}")
            try:
                folder.mkdir(parents=True, exist_ok=False)
                return cls(folder, **kw)
            except FileExistsError:
                continue
        raise OSError(f"{parent}: no free folder name for {base}")

    # ---- what the flight hands in (any thread; never blocks) --------------------------------
    def rel(self, t: float) -> float:
        """Seconds since the log was opened, for a monotonic clock reading."""
        return t - self.t0

    def step(self, t: float, row: dict) -> None:
        """One control step at monotonic time `t`: a telemetry row (plain numbers and strings)."""
        with self._cv:
            if self._stop:
                return
            if len(self._rows) >= MAX_PENDING:
                self._rows.popleft()
                self.dropped += 1
            self._rows.append((t, row))
            self.rows += 1
            st = row.get("state")
            if st:
                self.state = st

    def event(self, t: float, event: str, detail: str = "", state: str | None = None) -> None:
        """One event at monotonic time `t` (woken at once: on disk within milliseconds)."""
        key = event.split(":")[0].strip()
        with self._cv:
            if self._stop:
                return
            self.event_counts[key] = self.event_counts.get(key, 0) + 1
            if len(self._events) >= MAX_PENDING:
                self._events.popleft()
                self.dropped += 1
            self._events.append((t, self.state if state is None else state, event, detail))
            self.events += 1
            self._cv.notify()

    def write_text(self, name: str, text: str) -> Path:
        path = self.folder / name
        path.write_text(text)
        return path

    # ---- the worker ------------------------------------------------------------------------
    def _row_line(self, t: float, row: dict) -> str:
        if self._fields is None:
            self._fields = ["t_s", "wall_time"] + [k for k in row if k not in ("t_s", "wall_time")]
            os.write(self._tel, (",".join(self._fields) + "\n").encode())
        vals = {"t_s": round(self.rel(t), 4), "wall_time": f"{self.wall0 + self.rel(t):.3f}", **{
            k: v for k, v in row.items() if k not in ("t_s", "wall_time")}}
        return ",".join(_cell(vals.get(k)) for k in self._fields) + "\n"

    def _event_line(self, t: float, state: str, event: str, detail: str) -> str:
        return json.dumps({"t_s": round(self.rel(t), 3), "wall_time": round(self.wall0 + self.rel(t), 3),
                           "state": state, "event": event, "detail": detail}, default=str) + "\n"

    def _run(self) -> None:
        last_rows = self.clock()
        while True:
            with self._cv:
                if not self._events and not self._stop:
                    self._cv.wait(max(0.0, self.flush_period_s - (self.clock() - last_rows)))
                events = list(self._events)
                self._events.clear()
                due = self._stop or self.clock() - last_rows >= self.flush_period_s
                rows = []
                if due:
                    rows = list(self._rows)
                    self._rows.clear()
                stop = self._stop
            try:
                if events:
                    os.write(self._ev, "".join(self._event_line(*e) for e in events).encode())
                    if self.fsync:
                        os.fsync(self._ev)
                if due:
                    last_rows = self.clock()
                    if rows:
                        os.write(self._tel, "".join(self._row_line(t, r) for t, r in rows).encode())
                        if self.fsync:
                            os.fsync(self._tel)
            except Exception as exc:              # a full disk must not take the flight down
                if self.error is None:
                    self.error = f"{type(exc).__name__}: {exc}"
            if stop:
                break

    def close(self, summary: dict | None = None, timeout_s: float = 5.0) -> None:
        """Write what is pending, then `summary.json` (atomically: a temporary file renamed)."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout_s)
        for fd in (self._tel, self._ev):
            try:
                os.close(fd)
            except OSError:
                pass
        if summary is not None:
            tmp = self.folder / "summary.json.tmp"
            tmp.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
            os.replace(tmp, self.folder / "summary.json")


def _json_default(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return str(v)


# ---- reading back ----------------------------------------------------------------------------
def read_events(folder: str | Path) -> list[dict]:
    """Every complete line of events.jsonl (a killed flight's last line may be cut: skipped)."""
    out = []
    path = Path(folder) / "events.jsonl"
    if not path.exists():
        return out
    for line in path.read_text(errors="replace").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def read_telemetry(folder: str | Path) -> list[dict]:
    path = Path(folder) / "telemetry.csv"
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        # a line cut by a kill has too few cells (None values) or too many (a None key)
        return [r for r in csv.DictReader(fh) if None not in r and None not in r.values()]


def read_log(folder: str | Path) -> dict:
    """What a listing shows of one flight folder: its summary, or, for a flight without one
    (killed), what the events and telemetry say."""
    folder = Path(folder)
    out = {"folder": str(folder), "name": folder.name}
    summary_path = folder / "summary.json"
    if summary_path.exists():
        try:
            out["summary"] = json.loads(summary_path.read_text())
        except ValueError:
            out["summary"] = None
    if out.get("summary") is None:
        events = read_events(folder)
        rows = read_telemetry(folder)
        out["summary"] = None
        out["partial"] = {"events": len(events), "rows": len(rows),
                          "last_event": events[-1]["event"] if events else None,
                          "last_t_s": float(rows[-1]["t_s"]) if rows else None,
                          "last_state": rows[-1].get("state") if rows else None}
    return out


def list_logs(parent: str | Path) -> list[dict]:
    """Every flight folder under `parent` (with events.jsonl or summary.json), oldest first."""
    parent = Path(parent)
    if not parent.is_dir():
        return []
    folders = [p for p in sorted(parent.iterdir()) if p.is_dir()
               and ((p / "events.jsonl").exists() or (p / "summary.json").exists())]
    return [read_log(p) for p in folders]


def summary_line(entry: dict) -> str:
    """One line per flight for `groundstation logs`."""
    s = entry.get("summary")
    if s:
        wp = f"{s.get('waypoints_reached', '?')}/{s.get('waypoints_total', '?')} waypoints"
        dur = s.get("duration_s")
        dist = s.get("final_goal_distance_m")
        return (f"{entry['name']}: {'complete' if s.get('mission_complete') else 'ended early'} "
                f"({s.get('end_reason', '?')}), {wp}, "
                f"{'?' if dur is None else f'{dur:.1f}'} s, path {s.get('path_length_m', 0) or 0:.2f} m, "
                f"tracked {100 * (s.get('tracked_fraction') or 0):.1f} %, "
                f"final distance {'?' if dist is None else f'{dist:.2f}'} m")
    p = entry.get("partial") or {}
    t = p.get("last_t_s")
    return (f"{entry['name']}: no summary (killed or still flying): {p.get('rows', 0)} telemetry rows"
            f"{'' if t is None else f' to t = {t:.1f} s'}, last state {p.get('last_state') or '?'}, "
            f"last event {p.get('last_event') or '?'}")

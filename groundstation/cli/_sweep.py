"""The sweep runner: every run of a spec (cli/_sweep_spec.py) once, results on disk, resumable.

    spec = load_spec("configs/sweeps/paper.yaml", load_config())
    outcome = run_sweep(spec, Path("logs/sweep"), jobs=2)                 # or cluster="tcp://..."
    outcome.stored            # StoredRun per run, in the spec's order (summary, rows, path, lost)

Layout of OUT: `runs/<run id>/trajectory.csv` (the per-frame rows, as `sim` writes them) and
`runs/<run id>/summary.json` (the run, its fingerprint, its summary), each written to a
temporary file and renamed into place, the summary last: a run is on disk exactly when its
summary.json is, and a killed sweep leaves no half-written result. On start, a run whose
summary.json holds the same fingerprint is not run again (a changed configuration, world or
seed changes the fingerprint, and the run is done again). Runs go to the executor
(cli/_executors.py: this process, `jobs` local processes, or a Dask scheduler); a run that
fails is reported in one line and left off the disk, so the next start retries it.

Everything afterwards (results.csv, the tables, the plots) is read back from the disk, so a
resumed sweep and a fresh one, or one run on a cluster and one on local processes, give the
same files. The progress line (runs done, on disk already, elapsed, ETA) goes to stderr and
only to a terminal.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.cli._runs import jsonable, run_here, run_in_worker
from groundstation.cli._sweep_spec import Run, Spec

SUMMARY = "summary.json"
TRAJECTORY = "trajectory.csv"
TEXTURE_MAP = "texture_map.npz"      # with the planner on: the map the run ended with


# ---- files -------------------------------------------------------------------------------------
def write_atomic(path: Path, text: str) -> None:
    """`text` into `path` through a temporary file in the same folder and a rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def rows_csv(rows: list[dict]) -> str:
    """Per-frame rows as CSV text, floats with 4 decimals (as `sim` writes trajectory.csv)."""
    buf = io.StringIO()
    if rows:
        wr = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
        wr.writeheader()
        for row in rows:
            wr.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def _typed(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def save_result(out: Path, run: Run, fingerprint: str, result) -> None:
    """One run's result into OUT/runs/<id>/ (trajectory first, summary last)."""
    d = out / "runs" / run.id
    d.mkdir(parents=True, exist_ok=True)
    write_atomic(d / TRAJECTORY, rows_csv(result.rows))
    tmap = getattr(result, "texture_map", None)
    if tmap:
        tmp = d / (TEXTURE_MAP + ".part.npz")
        np.savez_compressed(tmp, **tmap)
        os.replace(tmp, d / TEXTURE_MAP)
    write_atomic(d / SUMMARY, json.dumps(jsonable({"run": run.describe(), "fingerprint": fingerprint,
                                                   "summary": result.summary}), indent=1) + "\n")


@dataclass
class StoredRun:
    """A run's result as stored: `summary` (JSON: non-finite numbers are None), and, read on
    first use, `rows` (numbers parsed back), `path_xy_m` and `lost` (per frame, as SimResult)."""
    run: Run
    folder: Path
    summary: dict
    _rows: list | None = field(default=None, repr=False)

    @property
    def rows(self) -> list[dict]:
        if self._rows is None:
            with open(self.folder / TRAJECTORY, newline="") as f:
                self._rows = [{k: _typed(v) for k, v in row.items()} for row in csv.DictReader(f)]
        return self._rows

    @property
    def texture_map(self) -> dict | None:
        """The run's texture map arrays (write_outputs saves the first trial's), if it had one."""
        f = self.folder / TEXTURE_MAP
        if not f.exists():
            return None
        with np.load(f) as z:
            return {k: z[k] for k in z.files}

    @property
    def path_xy_m(self) -> np.ndarray:
        return np.array([[r["x_true_m"], r["y_true_m"]] for r in self.rows], float).reshape(-1, 2)

    @property
    def lost(self) -> np.ndarray:
        return np.array([r["vo_status"] == "LOST" and r["state"] == "FLYING" for r in self.rows], bool)


def load_stored(out: Path, run: Run, fingerprint: str | None = None) -> StoredRun | None:
    """The run's stored result, or None when absent, unreadable or (with `fingerprint`) from
    another configuration."""
    d = out / "runs" / run.id
    try:
        data = json.loads((d / SUMMARY).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or not isinstance(data.get("summary"), dict):
        return None
    if fingerprint is not None and data.get("fingerprint") != fingerprint:
        return None
    if not (d / TRAJECTORY).is_file():
        return None
    return StoredRun(run, d, data["summary"])


# ---- progress ----------------------------------------------------------------------------------
def _clock(s: float) -> str:
    s = int(round(max(0.0, s)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """`sweep: 12/89 runs (3 on disk) [#####     ] 13 %  elapsed 1:02  ETA 6:40` on one line of
    a terminal, redrawn as runs finish; silent when `stream` is not a terminal. The ETA is the
    mean wall time per run finished in this session times the runs left."""

    WIDTH = 24

    def __init__(self, total: int, cached: int, stream=None, clock=time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.cached, self.done, self.failed = total, cached, cached, 0
        self.clock = clock
        self.t0 = clock()
        self._width = 0

    def line(self) -> str:
        elapsed = self.clock() - self.t0
        ran = self.done - self.cached
        left = self.total - self.done
        eta = _clock(elapsed / ran * left) if ran and left else ("0:00" if not left else "?")
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(round(frac * self.WIDTH))
        fail = f", {self.failed} failed" if self.failed else ""
        return (f"sweep: {self.done}/{self.total} runs ({self.cached} on disk{fail}) [{bar:<{self.WIDTH}}] "
                f"{100 * frac:3.0f} %  elapsed {_clock(elapsed)}  ETA {eta}")

    def draw(self) -> None:
        if self.enabled:
            text = self.line()
            self.stream.write("\r" + text + " " * max(0, self._width - len(text)))
            self.stream.flush()
            self._width = len(text)

    def step(self, failed: bool = False) -> None:
        self.done += 1
        self.failed += failed
        self.draw()

    def say(self, text: str) -> None:
        """A line of its own (a failure), above the progress line."""
        if self.enabled:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
        print(text, file=self.stream)
        self.draw()

    def close(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()


# ---- running -----------------------------------------------------------------------------------
@dataclass
class SweepOutcome:
    stored: list[StoredRun | None]       # per spec run, in order (None: failed or not run)
    ran: int
    cached: int
    failed: list[tuple[Run, str]]
    wall_s: float
    executor: str
    sim_s: float = 0.0                   # simulated time of the runs run now


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:200]}" if text else type(exc).__name__


def run_sweep(spec: Spec, out: Path, jobs: int = 1, cluster: str | None = None, client=None,
              progress_stream=None) -> SweepOutcome:
    """Run what is not on disk yet (module docstring); return every run's stored result."""
    from groundstation.cli._executors import execute

    out.mkdir(parents=True, exist_ok=True)
    prints = {r.id: r.fingerprint() for r in spec.runs}
    stored = [load_stored(out, r, prints[r.id]) for r in spec.runs]
    todo = [i for i, s in enumerate(stored) if s is None]
    cached = len(spec.runs) - len(todo)
    remote = bool(cluster) or client is not None or (jobs > 1 and len(todo) > 1)
    fn = run_in_worker if remote else run_here
    executor = (f"Dask scheduler {cluster}" if cluster else "a Dask client" if client is not None
                else f"{min(jobs, max(1, len(todo)))} local process(es)" if remote else "this process")
    bar = Progress(len(spec.runs), cached, progress_stream)
    bar.draw()
    failed: list[tuple[Run, str]] = []
    sim_s = 0.0
    wall0 = time.perf_counter()
    try:
        tasks = [(fn, (spec_scenario(spec.runs[i]), spec.runs[i].seed)) for i in todo]
        for k, result in execute(tasks, jobs, cluster, client=client):
            run = spec.runs[todo[k]]
            if isinstance(result, BaseException):
                failed.append((run, _one_line(result)))
                bar.say(f"sweep: run {run.id} failed: {_one_line(result)}")
                bar.step(failed=True)
                continue
            save_result(out, run, prints[run.id], result)
            stored[todo[k]] = load_stored(out, run)
            sim_s += float(result.summary.get("sim_time_s") or 0.0)
            bar.step()
    finally:
        bar.close()
    return SweepOutcome(stored, len(todo) - len(failed), cached, failed, time.perf_counter() - wall0, executor, sim_s)


def spec_scenario(run: Run):
    from groundstation.cli._runs import Scenario
    return Scenario(run.cfg, run.world_path, run.mission_path, run.state)


# ---- results ----------------------------------------------------------------------------------
RESULT_KEYS = ("reached_goal", "mission_complete", "end_reason", "path_length_m", "straight_length_m",
               "path_overhead_frac", "tracked_fraction", "first_lost_progress", "final_goal_distance_m",
               "final_estimate_error_m", "stalled", "frames", "sim_time_s", "wall_time_s")


def results_csv(spec: Spec, stored: list[StoredRun | None]) -> str:
    """One row per run on disk, in the spec's order: what it was (experiment, world, method,
    state, the effective value of every swept key, seed) and its summary's figures."""
    from groundstation.cli._sweep_spec import lookup

    buf = io.StringIO()
    cols = ["run", "experiment", "world", "method", "state", *spec.parameters, "seed", *RESULT_KEYS]
    wr = csv.writer(buf)
    wr.writerow(cols)
    for s in stored:
        if s is None:
            continue
        r = s.run
        vals = [r.id, r.experiment, r.world, r.method, r.state]
        vals += [_cell_text(lookup(r.cfg, k)) for k in spec.parameters]
        vals += [r.seed] + [_cell_text(s.summary.get(k)) for k in RESULT_KEYS]
        wr.writerow(vals)
    return buf.getvalue()


def _cell_text(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


@dataclass
class CellStats:
    key: tuple                  # Run.cell
    runs: list[StoredRun]

    def values(self, name: str) -> np.ndarray:
        v = [s.summary.get(name) for s in self.runs]
        return np.array([float(x) for x in v if x is not None and not isinstance(x, str)
                         and math.isfinite(float(x))], float)

    def rate(self, name: str) -> float:
        return float(np.mean([bool(s.summary.get(name)) for s in self.runs])) if self.runs else math.nan


def cells(stored: list[StoredRun | None]) -> list[CellStats]:
    """The runs grouped by cell (everything but the seed), in the spec's order."""
    out: dict[tuple, CellStats] = {}
    for s in stored:
        if s is not None:
            out.setdefault(s.run.cell, CellStats(s.run.cell, [])).runs.append(s)
    return list(out.values())


def _mean_std(v: np.ndarray, scale: float = 1.0, fmt: str = "{:.2f}", unit: str = "") -> str:
    if not len(v):
        return "–"
    if len(v) == 1:
        return fmt.format(scale * v[0]) + unit
    return f"{fmt.format(scale * v.mean())} ± {fmt.format(scale * v.std())}{unit}"


def summary_table(spec: Spec, stored: list[StoredRun | None]) -> str:
    """Markdown: one row per cell with reached, tracked, path, final distance, stalls."""
    head = ["Experiment", "World", "Method", "State", *spec.parameters, "Runs", "Reached", "Tracked frames",
            "Path [m]", "Final distance [m]", "Stalled"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in cells(stored):
        exp, world, method, state, params = c.key
        pv = dict(params)
        reached = sum(bool(s.summary.get("reached_goal")) for s in c.runs)
        stalled = sum(bool(s.summary.get("stalled")) for s in c.runs)
        row = [exp, world, method, state, *[_cell_text(pv[k]) if k in pv else "" for k in spec.parameters],
               str(len(c.runs)), f"{reached}/{len(c.runs)}",
               _mean_std(c.values("tracked_fraction"), 100.0, "{:.1f}", " %"),
               _mean_std(c.values("path_length_m")), _mean_std(c.values("final_goal_distance_m")),
               f"{stalled}/{len(c.runs)}"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def plot_series(spec: Spec, stored: list[StoredRun | None], key: str) -> tuple[list, list[tuple[str, list]]]:
    """For the swept `key`: the x values (in the spec's order of first appearance) and one series
    per combination of the other axes: (label, [CellStats or None per x])."""
    xs: list = []
    series: dict[str, dict] = {}
    for c in cells(stored):
        exp, world, method, state, params = c.key
        pv = dict(params)
        if key not in pv:
            continue
        x = pv[key]
        if x not in xs:
            xs.append(x)
        others = [f"{k}={_cell_text(v)}" for k, v in params if k != key]
        label = " ".join([exp, world, method, state] + others)
        series.setdefault(label, {})[json.dumps(x, default=str)] = c
    return xs, [(label, [d.get(json.dumps(x, default=str)) for x in xs]) for label, d in series.items()]


def write_plots(spec: Spec, stored: list[StoredRun | None], folder: Path) -> list[Path]:
    """One picture per swept key: reached fraction, tracked fraction and path length against it."""
    from ui.plots import Panel, write_panels

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for key in spec.parameters:
        xs, series = plot_series(spec, stored, key)
        if not xs:
            continue
        numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs)
        if numeric:                                   # lines join the values in their order
            order = sorted(range(len(xs)), key=lambda i: xs[i])
            xs = [xs[i] for i in order]
            series = [(lab, [cs[i] for i in order]) for lab, cs in series]
        panels = [
            Panel("reached", "share of runs", [(lab, [c.rate("reached_goal") if c else math.nan for c in cs], None)
                                               for lab, cs in series], (0.0, 1.0)),
            Panel("tracked fraction", "mean ± std", [(lab, [_m(c, "tracked_fraction") for c in cs],
                                                      [_s(c, "tracked_fraction") for c in cs]) for lab, cs in series],
                  (0.0, 1.0)),
            Panel("path length", "m, mean ± std", [(lab, [_m(c, "path_length_m") for c in cs],
                                                    [_s(c, "path_length_m") for c in cs]) for lab, cs in series]),
        ]
        name = "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in key)
        path = folder / f"{name}.png"
        write_panels(path, f"{spec.name}: against {key}", key, [_cell_text(x) for x in xs], panels,
                     [float(x) for x in xs] if numeric else None)
        written.append(path)
    return written


def _m(c: CellStats | None, name: str) -> float:
    v = c.values(name) if c is not None else np.zeros(0)
    return float(v.mean()) if len(v) else math.nan


def _s(c: CellStats | None, name: str) -> float:
    v = c.values(name) if c is not None else np.zeros(0)
    return float(v.std()) if len(v) else math.nan

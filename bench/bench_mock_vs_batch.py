"""Benchmark: does a mock flight localize like the batch simulator? (issue 9)

    .venv/bin/python bench/bench_mock_vs_batch.py [--flights 5] [--worlds test_gap_detour paper_plain_strip]
                                                  [--state mocap] [--config my.yaml] [--json]

Per world (with its mission of the same name, active, the same state source), N flights each:
- batch: `groundstation sim` in simulated time (seeds 0..N-1, in this process, one at a time);
- mock:  `groundstation fly --mission M --uri udp://127.0.0.1:PORT --camera sim --mocap sim
         --world W --viewer none --log-dir DIR --seed S`, the real cflib over UDP to the
         simulated Crazyflie, in real time (~30-60 s a flight), one after the other, each on a
         free loopback port.
Prints the tracked fraction of the flying frames of each flight, their mean and range, and
the difference mock - batch in percentage points, with the machine's load before and after
(`os.getloadavg`: mock flights are real time and feel a busy machine). Targets (issue 9): the
difference within 3 points, and at least 97 % on test_gap_detour.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from groundstation.cli._runs import Scenario, run_one  # noqa: E402
from groundstation.config import load_config  # noqa: E402

MOCK_TIMEOUT_S = 300.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def paths(world: str) -> tuple[str, str]:
    return str(ROOT / "configs" / "worlds" / f"{world}.yaml"), str(ROOT / "configs" / "missions" / f"{world}.yaml")


def batch_flight(world: str, state: str, seed: int, config: str | None) -> dict:
    w, m = paths(world)
    s = run_one(Scenario(load_config(config), w, m, state), seed)[0].summary
    return {"tracked_fraction": s["tracked_fraction"], "mission_complete": s["mission_complete"],
            "end_reason": s["end_reason"]}


def mock_flight(world: str, state: str, seed: int, config: str | None, log_root: Path) -> dict:
    w, m = paths(world)
    log_dir = log_root / f"{world}_{seed}"
    cmd = [sys.executable, "-m", "groundstation", "fly", "--mission", m, "--uri", f"udp://127.0.0.1:{free_udp_port()}",
           "--camera", "sim", "--mocap", "sim", "--world", w, "--viewer", "none", "--state", state,
           "--log-dir", str(log_dir), "--seed", str(seed)]
    if config:
        cmd += ["--config", config]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=MOCK_TIMEOUT_S, cwd=ROOT)
    summaries = sorted(log_dir.glob("*/summary.json"))
    if not summaries:
        return {"tracked_fraction": float("nan"), "mission_complete": False,
                "end_reason": f"no summary (exit {r.returncode}): {r.stderr.strip()[-200:]}"}
    s = json.loads(summaries[-1].read_text())
    return {"tracked_fraction": s.get("tracked_fraction", float("nan")), "mission_complete": s["mission_complete"],
            "end_reason": s["end_reason"], "frames_flying": s.get("frames_flying")}


def stats(flights: list[dict]) -> dict:
    t = np.array([f["tracked_fraction"] for f in flights], float)
    return {"mean": float(np.nanmean(t)), "min": float(np.nanmin(t)), "max": float(np.nanmax(t)),
            "complete": sum(bool(f["mission_complete"]) for f in flights), "n": len(flights)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=5, help="flights of each kind per world (default 5)")
    ap.add_argument("--worlds", nargs="+", default=["test_gap_detour", "paper_plain_strip"])
    ap.add_argument("--state", choices=("mocap", "vo"), default="mocap")
    ap.add_argument("--config", help="configuration YAML merged over configs/default.yaml (both kinds)")
    ap.add_argument("--log-dir", help="keep the mock flights' log folders here (default: a temporary folder)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    out = {"state": args.state, "flights": args.flights, "load_before": load0, "worlds": {}}
    with tempfile.TemporaryDirectory() as tmp:
        log_root = Path(args.log_dir) if args.log_dir else Path(tmp)
        for world in args.worlds:
            seeds = list(range(args.flights))
            batch = [batch_flight(world, args.state, s, args.config) for s in seeds]
            mock = [mock_flight(world, args.state, s, args.config, log_root) for s in seeds]
            b, k = stats(batch), stats(mock)
            out["worlds"][world] = {"batch": batch, "mock": mock, "batch_stats": b, "mock_stats": k,
                                    "difference_pp": 100.0 * (k["mean"] - b["mean"])}
            if not args.json:
                fmt = lambda fl: " ".join(f"{100 * f['tracked_fraction']:.1f}" for f in fl)
                print(f"{world} ({args.state}, active), tracked % of the flying frames:")
                print(f"  batch {fmt(batch)}  mean {100 * b['mean']:.1f} (range {100 * b['min']:.1f}-"
                      f"{100 * b['max']:.1f}), complete {b['complete']}/{b['n']}")
                print(f"  mock  {fmt(mock)}  mean {100 * k['mean']:.1f} (range {100 * k['min']:.1f}-"
                      f"{100 * k['max']:.1f}), complete {k['complete']}/{k['n']}")
                print(f"  mock - batch: {out['worlds'][world]['difference_pp']:+.1f} points", flush=True)
    out["load_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"load average before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, after "
              f"{out['load_after'][0]:.2f} {out['load_after'][1]:.2f} {out['load_after'][2]:.2f} "
              f"({os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

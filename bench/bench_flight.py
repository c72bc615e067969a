"""Benchmark: a long mock flight through `groundstation fly --sim` with the whole flight log on.

    .venv/bin/python bench/bench_flight.py [--seconds 120] [--world configs/worlds/arena_home.yaml]
                                           [--viewer serve|none] [--json] [--keep DIR]

One real-time mock flight (the real cflib over UDP to the simulated Crazyflie served in this
process, the simulated camera behind the signal gate, the simulated mocap), back and forth along
the world's mission for `--seconds` of flight (then `flight.max_flight_s` lands it), with the
Rerun recording, camera.avi, telemetry and events written as in any flight. The camera stamps
frames at delivery (`sim_camera.stamp: delivery`, what a PC grab thread does), so a frame's
`t_s` is its grab time. Measured:

1. frame grab -> setpoint sent, per control step while FLYING: grab -> the step handing the
   command to the link (`ms_frame_to_setpoint` of telemetry.csv), plus hand-over -> the
   streamer's send of that very setpoint (matched by value in the streamer's trace); median,
   p99 and max (target p99 <= 15 ms);
2. control steps missed at 30 Hz: frames the camera delivered that no step processed (gaps in
   the processed frames' sequence numbers while FLYING; target 0), and steps that waited out
   `flight.frame_wait_s` without a frame;
3. the log folder's megabytes per minute of flight, by file (target <= 150).

The machine's load average is printed with the figures: on a shared 2-core machine they vary.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _mission(path: Path, base: Path, legs: int, start_xy) -> Path:
    """The world's mission flown back and forth `legs` times (goal -> start -> goal -> ...)."""
    import yaml
    goal = yaml.safe_load(base.read_text())["waypoints"][-1]
    text = base.read_text().split("waypoints:")[0]
    wps = [goal if k % 2 == 0 else [float(start_xy[0]), float(start_xy[1])] for k in range(legs)]
    path.write_text(text + "waypoints:\n" + "".join(f"  - [{x}, {y}]\n" for x, y in wps))
    return path


def _percentile(a, q):
    return float(np.percentile(a, q)) if len(a) else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--world", default=str(ROOT / "configs/worlds/arena_home.yaml"))
    ap.add_argument("--mission", default=None, help="default: configs/missions/<world name>.yaml")
    ap.add_argument("--viewer", default="serve", choices=("serve", "none"))
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--keep", help="keep the log folder under this folder")
    ap.add_argument("--no-jitter", action="store_true",
                    help="sim_camera.latency_jitter_ms 0: deliveries exactly 33 ms apart (the default 2 ms "
                         "jitter is a USB capture's; more bunches two deliveries into one step)")
    args = ap.parse_args()

    from drivers.crazyflie.link import CrazyflieLink
    from drivers.sim.world import load_world
    from groundstation.cli import build_parser, configure_output
    from groundstation.cli import fly
    from ui.flightlog import read_telemetry

    world = load_world(args.world)
    base_mission = Path(args.mission or ROOT / "configs/missions" / f"{Path(args.world).stem}.yaml")
    tmp = Path(tempfile.mkdtemp(prefix="bench_flight_"))
    parent = Path(args.keep) if args.keep else tmp / "logs"
    gx, gy = load_mission_goal(base_mission)
    leg_s = np.hypot(gx - world.start[0], gy - world.start[1]) / 0.4 + 4.0
    mission = _mission(tmp / "bench_mission.yaml", base_mission, max(2, int(args.seconds / leg_s) + 2), world.start)
    cfg = tmp / "bench.yaml"
    cfg.write_text(f"flight:\n  max_flight_s: {args.seconds}\nsim_camera:\n  stamp: delivery\n"
                   + ("  latency_jitter_ms: 0.0\n" if args.no_jitter else ""))

    # Instruments, on the link of this flight only: the streamer's trace of what it sent, and
    # the hand-over time of every command.
    handed: list[tuple[float, tuple]] = []
    original_connect = CrazyflieLink.connect.__func__

    def connect(cls, *a, **kw):
        link = original_connect(cls, *a, **kw)
        link.streamer.trace = []
        inner = link.streamer.command

        def command(cmd):
            handed.append((time.monotonic(), (cmd.vx_body_mps, cmd.vy_body_mps, cmd.yaw_rate_dps, cmd.z_m)))
            inner(cmd)
        link.streamer.command = command
        links.append(link)
        return link

    links: list = []
    CrazyflieLink.connect = classmethod(connect)
    configure_output(False)
    load = os.getloadavg()
    t_wall = time.monotonic()
    try:
        fargs = build_parser().parse_args(["fly", "--sim", "--world", args.world, "--mission", str(mission),
                                           "--config", str(cfg), "--viewer", args.viewer, "--log-dir", str(parent)])
        with contextlib.redirect_stdout(sys.stderr if args.json else sys.stdout):   # --json: one object on stdout
            code = fly.run(fargs)
    finally:
        CrazyflieLink.connect = classmethod(original_connect)
    wall_s = time.monotonic() - t_wall
    load_end = os.getloadavg()
    (folder,) = [p for p in parent.iterdir() if p.is_dir()][-1:]
    summary = json.loads((folder / "summary.json").read_text())
    rows = read_telemetry(folder)

    # 1. grab -> hand-over (telemetry) + hand-over -> sent (trace), per FLYING step with a frame
    trace = [(t, sp[1:]) for t, sp in links[0].streamer.trace if sp[0] == "hover"] if links else []
    ti = 0
    send_delay = []
    for t_h, vals in handed:
        while ti < len(trace) and trace[ti][0] < t_h - 1e-4:
            ti += 1
        j = ti
        while j < len(trace) and trace[j][1] != vals and trace[j][0] < t_h + 0.5:
            j += 1
        send_delay.append((trace[j][0] - t_h) * 1e3 if j < len(trace) and trace[j][1] == vals else float("nan"))
    stepped = [r for r in rows if r.get("ms_frame_to_setpoint")]
    n = min(len(stepped), len(send_delay))
    lat = [float(stepped[i]["ms_frame_to_setpoint"]) + send_delay[i] for i in range(n)
           if stepped[i]["state"] == "FLYING" and np.isfinite(send_delay[i])]
    handover = [float(r["ms_frame_to_setpoint"]) for r in stepped if r["state"] == "FLYING"]
    step = [float(r["ms_step"]) for r in stepped if r["state"] == "FLYING" and r.get("ms_step")]

    # 2. missed control steps
    flying = [r for r in rows if r["state"] == "FLYING"]
    seqs = [int(r["frame_seq"]) for r in flying if r.get("frame_seq")]
    missed = int(sum(max(0, b - a - 1) for a, b in zip(seqs, seqs[1:])))
    frameless = sum(1 for r in flying if not r.get("frame_seq"))

    # 3. megabytes per minute
    minutes = max(1e-6, summary.get("duration_s", 0.0) / 60.0)
    sizes = {p.name: p.stat().st_size for p in folder.iterdir() if p.is_file()}
    total_mb = sum(sizes.values()) / 1e6
    result = {
        "exit": code, "end_reason": summary.get("end_reason"), "flight_s": round(summary.get("duration_s", 0.0), 1),
        "wall_s": round(wall_s, 1), "world": Path(args.world).stem, "viewer": args.viewer,
        "latency_jitter": not args.no_jitter,
        "flying_steps": len(flying), "frames_processed": len(seqs),
        "grab_to_setpoint_ms": {"median": round(_percentile(lat, 50), 2), "p99": round(_percentile(lat, 99), 2),
                                "max": round(max(lat), 2) if lat else None, "n": len(lat)},
        "grab_to_handover_ms": {"median": round(_percentile(handover, 50), 2),
                                "p99": round(_percentile(handover, 99), 2)},
        "step_ms": {"median": round(_percentile(step, 50), 2), "p99": round(_percentile(step, 99), 2)},
        "handover_to_sent_ms": {"median": round(_percentile([d for d in send_delay if np.isfinite(d)], 50), 2),
                                "p99": round(_percentile([d for d in send_delay if np.isfinite(d)], 99), 2)},
        "missed_control_steps": missed, "frameless_steps": frameless,
        "log_mb": round(total_mb, 1), "log_mb_per_min": round(total_mb / minutes, 1),
        "mb_per_min_by_file": {k: round(v / 1e6 / minutes, 2) for k, v in sorted(sizes.items(), key=lambda kv: -kv[1])},
        "video": summary.get("video"), "viewer_stats": summary.get("viewer"),
        "tracked_fraction": round(summary.get("tracked_fraction", 0.0), 3),
        "load_avg_start_end": [round(load[0], 2), round(load_end[0], 2)], "cpus": os.cpu_count(),
        "folder": str(folder) if args.keep else None,
    }
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        print(json.dumps(result))
        return 0
    g = result["grab_to_setpoint_ms"]
    print(f"mock flight over {result['world']}: {result['flight_s']} s ({result['end_reason']}), viewer {args.viewer}, "
          f"simulated latency jitter {'on' if result['latency_jitter'] else 'off'}, "
          f"load {result['load_avg_start_end'][0]} -> {result['load_avg_start_end'][1]} on {result['cpus']} CPUs")
    print(f"grab -> setpoint sent: median {g['median']} ms, p99 {g['p99']} ms, max {g['max']} ms over {g['n']} "
          f"steps (grab -> hand-over median {result['grab_to_handover_ms']['median']} ms, hand-over -> sent "
          f"median {result['handover_to_sent_ms']['median']} ms; the loop step itself median "
          f"{result['step_ms']['median']} ms, p99 {result['step_ms']['p99']} ms)  [target p99 <= 15 ms]")
    print(f"control steps missed at 30 Hz: {missed} of {len(seqs) + missed} frames delivered while flying "
          f"({frameless} steps waited out frame_wait_s)  [target 0]")
    print(f"log folder: {result['log_mb']} MB = {result['log_mb_per_min']} MB/min  [target <= 150]: "
          + ", ".join(f"{k} {v}" for k, v in result["mb_per_min_by_file"].items() if v >= 0.05))
    return 0


def load_mission_goal(path: Path) -> tuple[float, float]:
    import yaml
    m = yaml.safe_load(path.read_text())
    x, y = m["waypoints"][-1]
    return float(x), float(y)


if __name__ == "__main__":
    sys.exit(main())

"""`groundstation logs`: the past flights in a log folder, one line each (ui/flightlog.py).

    groundstation logs [--log-dir logs] [--json]

A flight with a summary shows whether it completed its mission and why it ended, waypoints
reached of total, duration, path length, tracked share and final distance; a flight without one
(killed, or still flying) what its telemetry and events say: rows, last time, last state and
event. The command to replay a flight's video is printed with each folder that has one.
"""
from __future__ import annotations

import json
from pathlib import Path

from groundstation.cli import UsageError
from groundstation.config import quote

NAME = "logs"
HELP = "list past flights (groundstation fly's log folders) with their summary line"


def add_arguments(p) -> None:
    p.add_argument("--log-dir", default="logs", help="the folder fly wrote its flights into (default logs)")
    p.add_argument("--json", action="store_true", help="print one JSON list on stdout")


def run(args) -> int:
    from ui.flightlog import list_logs, summary_line
    parent = Path(args.log_dir)
    if not parent.is_dir():
        raise UsageError(f"--log-dir: {quote(str(parent), 120, repr_=False)} is not a folder")
    entries = list_logs(parent)
    if args.json:
        print(json.dumps(entries, default=str))
        return 0
    if not entries:
        print(f"no flights in {parent}")
        return 0
    for e in entries:
        print(summary_line(e))
        video = Path(e["folder"]) / "camera.avi"
        if video.exists():
            print(f"    replay: groundstation replay --camera file:{video}")
    return 0

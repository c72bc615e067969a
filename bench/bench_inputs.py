"""Benchmark of refusing hostile input (issue 15): wall time and peak memory (ru_maxrss of a fresh
`groundstation` process, from os.wait4) of each worst input, with its exit status and the one
line it printed. Target: every row under 2 s and 300 MB, exit 2.

    .venv/bin/python bench/bench_inputs.py [--json] [--repeat 3]
    .venv/bin/python bench/bench_inputs.py --packets-only     # the datagram rows alone
    .venv/bin/python bench/bench_inputs.py --texture-cost     # bytes per generated px, per texture
    .venv/bin/python bench/bench_inputs.py --world-checksums  # sha256 of every shipped world's pixels

Prints figures; asserts nothing. The time includes starting Python and importing numpy/OpenCV
(the `baseline` row: `groundstation --help`).

The datagram rows start `groundstation sim-crazyflie` in a fresh process, send it the worst
datagrams (the four that used to kill its receive thread, 60 000-byte ones, a flood of random
ones over every port and length 0..64) as fast as one socket can, waits until a ping is echoed
(the backlog served: the kernel drops what overflows the receive buffer, as the server's last
line counts), then has the real cflib connect and read a parameter back; the time runs from the
first datagram sent to that read. The peak memory is the server's (ru_maxrss after SIGTERM),
its exit status the one SIGTERM gave.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "configs" / "missions" / "paper_plain_strip.yaml"
WORLD = ROOT / "configs" / "worlds" / "paper_plain_strip.yaml"
sys.path.insert(0, str(ROOT / "tests"))          # the hostile inputs the tests use, one copy
from hostile_inputs import bomb, cflib_connects_and_reads_a_param  # noqa: E402



def world(floor: str = "  size_m: [14, 8]\n  resolution: 0.005\n", patch: str | None = None) -> str:
    patches = f"  patches:\n    - {patch}\n" if patch else ""
    return f"floor:\n{floor}{patches}start: [1, 1, 0]\n"


def png_declaring(width: int, height: int) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b""))


def cases(d: Path) -> list[tuple[str, list[str]]]:
    """(name, argv) of every worst input; files written into `d`."""
    def f(name: str, content: str | bytes) -> str:
        p = d / name
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
        return str(p)

    big = d / "50mb.yaml"
    with open(big, "wb") as fh:
        fh.truncate(50_000_000)
    sim = lambda w: ["sim", "--world", w, "--mission", str(MISSION), "--out", str(d / "out")]  # noqa: E731
    cfg = lambda c: ["sim-crazyflie", "--port", "0", "--config", c]                         # noqa: E731
    f("floor.png", png_declaring(60000, 60000))
    cal = ["calibrate", "--camera", f"file:{d}", "--board", "9x6", "--square-mm", "25"]
    return [
        ("baseline: groundstation --help", ["--help"]),
        ("config: 371-byte alias bomb under apf.lam", cfg(f("bomb.yaml", f"apf:\n  lam: {bomb()}\n"))),
        ("config: 5 MB", cfg(f("5mb.yaml", "apf:\n  lam: [" + ",".join(["1"] * 2_500_000) + "]\n"))),
        ("config: 50 MB", cfg(str(big))),
        ("config: '[' x 5000", cfg(f("brackets.yaml", "[" * 5000 + "\n"))),
        ("config: 3000-level flow mapping", cfg(f("flow.yaml", "apf: " + "{a: " * 3000 + "1" + "}" * 3000))),
        ("config: 3000-level block mapping (4.5 MB)", cfg(f("block.yaml", "".join(" " * i + f"k{i}:\n"
                                                                             for i in range(3000))))),
        ("config: 500 000 values in 1 MB", cfg(f("many.yaml", "apf:\n  lam: [" + ",".join(["1"] * 500_000) + "]\n"))),
        ("config: !!python/object/apply", cfg(f("py.yaml", "apf: !!python/object/apply:os.system ['true']\n"))),
        ("world (sim-crazyflie): alias bomb", ["sim-crazyflie", "--port", "0", "--world",
                                               f("wbomb.yaml", f"start: {bomb()}\n")]),
        ("mission (sim): alias bomb", ["sim", "--world", str(WORLD), "--mission", f("mbomb.yaml", f"name: {bomb()}\n"),
                                       "--out", str(d / "out")]),
        ("world: wood scale_m 1e-9", sim(f("w1.yaml", world(patch="{texture: wood, rect: [0, 0, 2, 2], scale_m: 1.0e-9}")))),
        ("world: gravel scale_m 50", sim(f("w2.yaml", world(patch="{texture: gravel, rect: [0, 0, 2, 2], scale_m: 50}")))),
        ("world: gravel scale_m 1000", sim(f("w3.yaml", world(patch="{texture: gravel, rect: [0, 0, 2, 2], scale_m: 1000}")))),
        ("world: gravel scale_m 1e12", sim(f("w4.yaml", world(patch="{texture: gravel, rect: [0, 0, 2, 2], scale_m: 1.0e12}")))),
        ("world: 150 m x 150 m at 5 mm", sim(f("w5.yaml", world("  size_m: [150, 150]\n  resolution: 0.005\n")))),
        ("world: rotated patch on 140 m", sim(f("w6.yaml", world("  size_m: [140, 20]\n  resolution: 0.02\n",
                                                                "{texture: wood, rect: [0, 0, 140, 20], angle_deg: 30}")))),
        ("world: rotated patch on the whole 14x8 m", sim(f("w7.yaml", world(patch="{texture: wood, rect: [0, 0, 14, 8], "
                                                                              "angle_deg: 30}")))),
        ("world: resolution 1e-320", sim(f("w8.yaml", world("  size_m: [14, 8]\n  resolution: 1.0e-320\n")))),
        ("world: polyline of 2000 long segments", sim(f("w9.yaml", world(
            patch="{texture: gravel, width_m: 1, polyline: [" + ",".join(f"[{0 if i % 2 else 14}, {i % 9}]"
                                                                           for i in range(2000)) + "]}")))),
        ("world: PNG declaring 60000x60000 px", sim(f("w10.yaml", "floor: {image: floor.png, resolution: 0.005}\n"
                                                                  "start: [1, 1, 0]\n"))),
        ("calibrate --out /proc/x.yaml", cal + ["--out", "/proc/x.yaml"]),
        ("calibrate --out <a folder>", cal + ["--out", str(d)]),
        ("calibrate --board 99999999999x6", cal[:4] + ["99999999999x6", "--square-mm", "25", "--out", str(d / "c.yaml")]),
        ("calibrate --square-mm 1e-300", cal[:6] + ["1e-300", "--out", str(d / "c.yaml")]),
        ("calibrate --max-edge-px nan", cal + ["--out", str(d / "c.yaml"), "--max-edge-px", "nan"]),
        ("calibrate --timeout-s nan", cal + ["--out", str(d / "c.yaml"), "--timeout-s", "nan"]),
        ("sim-crazyflie --port 65000", ["sim-crazyflie", "--port", "65000"]),
        ("sim-crazyflie --latency-ms nan", ["sim-crazyflie", "--latency-ms", "nan"]),
        ("sim-crazyflie --cut-at nan", ["sim-crazyflie", "--cut-at", "nan"]),
        ("sim-crazyflie --loss-up 2", ["sim-crazyflie", "--loss-up", "2"]),
        ("sim --out /proc/x", ["sim", "--world", str(WORLD), "--mission", str(MISSION), "--out", "/proc/x"]),
        ("sim --rrd /proc/x.rrd", sim(str(WORLD)) + ["--rrd", "/proc/x.rrd"]),
        ("sim --seed -1", sim(str(WORLD)) + ["--seed", "-1"]),
        ("sim: start off the floor", sim(f("w11.yaml", world().replace("start: [1, 1, 0]", "start: [20, 1, 0]")))),
        ("replay --goal-dir 1e300", ["replay", "--camera", f"file:{d}/none.avi", "--goal-dir", "1e300"]),
        ("replay --rrd /proc/x.rrd", ["replay", "--camera", f"file:{d}", "--rrd", "/proc/x.rrd"]),
        ("bench --frames 2000", ["bench", "--frames", "2000"]),
        ("bench --frames 10000000", ["bench", "--frames", "10000000"]),
    ]


def run(argv: list[str], timeout_s: float = 120.0) -> dict:
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.monotonic()
        p = subprocess.Popen([sys.executable, "-m", "groundstation", *argv], stdout=out, stderr=err,
                             stdin=subprocess.DEVNULL, cwd=ROOT)
        timer = threading.Timer(timeout_s, p.kill)
        timer.start()
        try:
            _, status, usage = os.wait4(p.pid, 0)
        finally:
            timer.cancel()
        seconds = time.monotonic() - t0
        err.seek(0)
        lines = err.read().decode(errors="replace").strip().splitlines()
        return {"exit": os.waitstatus_to_exitcode(status), "seconds": seconds, "peak_mb": usage.ru_maxrss / 1024,
                "stderr_lines": len(lines), "traceback": any("Traceback" in x for x in lines),
                "line": lines[-1] if lines else ""}


def _maxrss_bytes(argv: list[str]) -> float:
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    if os.waitstatus_to_exitcode(status):
        raise SystemExit(p.stderr.read().decode())
    return usage.ru_maxrss * 1024.0


def texture_cost() -> None:
    """Bytes per generated pixel of each texture on a 2000x2000 px patch (and a rotated 1400x1400
    one, generated on 1982x1982 px): (ru_maxrss with the patch - without) / generated px, each in
    a fresh process."""
    with tempfile.TemporaryDirectory() as d:
        def peak(text: str) -> float:
            p = Path(d) / f"t{time.monotonic_ns()}.yaml"
            p.write_text(text)
            code = f"import sys; sys.path.insert(0, {str(ROOT)!r}); from drivers.sim.world import load_world; " \
                   f"load_world({str(p)!r})"
            return _maxrss_bytes([sys.executable, "-c", code])
        floor = "floor:\n  size_m: [10, 10]\n  resolution: 0.005\n"
        bare = peak(floor + "start: [1, 1, 0]\n")
        print(f"{'texture':10s} {'B/px':>6s} {'B/px rotated 30 deg':>20s}")
        for kind in ("plain", "gravel", "brick", "wood", "tiles", "carpet", "noise", "checker"):
            flat = peak(floor + f"  patches:\n    - {{texture: {kind}, rect: [0, 0, 10, 10]}}\nstart: [1, 1, 0]\n")
            rot = peak(floor + f"  patches:\n    - {{texture: {kind}, rect: [0, 0, 7, 7], angle_deg: 30}}\n"
                               "start: [1, 1, 0]\n")
            print(f"{kind:10s} {(flat - bare) / 4e6:6.1f} {(rot - bare) / 1982 ** 2:20.1f}")


def world_checksums() -> None:
    sys.path.insert(0, str(ROOT))
    from drivers.sim.world import load_world
    for p in sorted((ROOT / "configs" / "worlds").glob("*.yaml")):
        w = load_world(p)
        print(f"{p.stem:20s} {w.floor_gray.shape[1]}x{w.floor_gray.shape[0]}  "
              f"{hashlib.sha256(w.floor_gray.tobytes()).hexdigest()}")


# ---- datagrams to a running sim-crazyflie ----------------------------------------------------
WORST = [b"\xf0" + bytes(range(31)), b"\xd2" + bytes(31),
         b"\x23\x00\xff\xfe\x00\xc3\x28\x00\x08\x01",
         b"\x23\x00" + b"abcdefghijklm" + b"\x00" + b"nopqrstuvwxyzab" + b"\x00"]


def packet_cases() -> list[tuple[str, object]]:
    """(name, a function returning the datagrams to send)."""
    import random

    def flood(n: int, seed: int = 0):
        rng = random.Random(seed)
        return [bytes([rng.randrange(256)]) + rng.randbytes(rng.randrange(65)) for _ in range(n)]
    return [
        ("sim-crazyflie: no datagram, then cflib (baseline)", lambda: []),
        ("sim-crazyflie: the 4 worst datagrams x 1000", lambda: WORST * 1000),
        ("sim-crazyflie: 10 000 datagrams of 60 000 bytes", lambda: [b"\xfc" + bytes(59_999)] * 10_000),
        ("sim-crazyflie: flood of 100 000 random datagrams", lambda: flood(100_000)),
    ]


def _echoed(sock, port: int, timeout_s: float = 20.0) -> bool:
    """A link ping from `sock`, resent every 0.2 s, until the sim echoes it."""
    import socket
    import struct
    sock.settimeout(0.2)
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        token = b"\xfc" + struct.pack("<Bd", 0, time.time())
        sock.sendto(token, ("127.0.0.1", port))
        t_wait = time.monotonic() + 0.2
        while time.monotonic() < t_wait:
            try:
                if sock.recv(2048) == token:
                    return True
            except (socket.timeout, ConnectionRefusedError):
                break
    return False


def run_packets(make) -> dict:
    import signal
    import socket
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    datagrams = make()
    sys.path.insert(0, str(ROOT))
    import logging
    from drivers.crazyflie.connect import init_drivers
    init_drivers()                                    # imported and set up before the clock starts
    logging.getLogger("cflib").setLevel(logging.ERROR)   # "could not save cache": no TOC cache wanted here
    with tempfile.TemporaryFile() as err:
        p = subprocess.Popen([sys.executable, "-m", "groundstation", "sim-crazyflie", "--port", str(port),
                              "--no-mocap"], stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, cwd=ROOT)
        line = p.stdout.readline().decode()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        t0 = time.monotonic()
        for d in datagrams:
            sock.sendto(d, ("127.0.0.1", port))
        t_sent = time.monotonic()
        # cflib never retransmits over UDP: a handshake datagram that meets a receive buffer still
        # full of the flood is lost for good (CRTP.md §1). So first wait for the sim to have served
        # the backlog (a ping, resent until it is echoed), then connect.
        drained = _echoed(sock, port)
        ok = line.startswith("listening") and drained and cflib_connects_and_reads_a_param(f"udp://127.0.0.1:{port}", 20.0)
        seconds = time.monotonic() - t0
        sock.close()
        p.send_signal(signal.SIGTERM)
        timer = threading.Timer(10.0, p.kill)
        timer.start()
        try:
            _, status, usage = os.wait4(p.pid, 0)
        finally:
            timer.cancel()
        err.seek(0)
        lines = err.read().decode(errors="replace").strip().splitlines()
    return {"exit": os.waitstatus_to_exitcode(status), "seconds": seconds, "send_s": t_sent - t0,
            "peak_mb": usage.ru_maxrss / 1024, "answered": ok, "datagrams": len(datagrams),
            "stderr_lines": len(lines), "traceback": any("Traceback" in x for x in lines),
            "line": lines[-1] if lines else ""}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one JSON object instead of the table")
    ap.add_argument("--repeat", type=int, default=1, help="runs per input; the worst is reported")
    ap.add_argument("--packets-only", action="store_true", help="only the datagram rows (sim-crazyflie)")
    ap.add_argument("--texture-cost", action="store_true", help="measure bytes per generated pixel instead")
    ap.add_argument("--world-checksums", action="store_true", help="print the shipped worlds' pixel checksums")
    args = ap.parse_args()
    if args.texture_cost:
        return texture_cost()
    if args.world_checksums:
        return world_checksums()
    rows = {}
    with tempfile.TemporaryDirectory() as d:
        for name, argv in ([] if args.packets_only else cases(Path(d))):
            runs = [run(argv) for _ in range(max(1, args.repeat))]
            worst = max(runs, key=lambda r: r["seconds"])
            worst["peak_mb"] = max(r["peak_mb"] for r in runs)
            rows[name] = worst
            if not args.json:
                ok = worst["exit"] in (0, 2) and worst["stderr_lines"] <= 1 and not worst["traceback"]
                print(f"{name:44s} exit {worst['exit']}  {worst['seconds']:5.2f} s  {worst['peak_mb']:6.1f} MB  "
                      f"{'' if ok else 'NOT CLEAN  '}{worst['line'][:100]}", flush=True)
    for name, make in packet_cases():
        runs = [run_packets(make) for _ in range(max(1, args.repeat))]
        worst = max(runs, key=lambda r: r["seconds"])
        worst["peak_mb"] = max(r["peak_mb"] for r in runs)
        worst["answered"] = all(r["answered"] for r in runs)
        rows[name] = worst
        if not args.json:
            ok = worst["answered"] and worst["exit"] == 0 and not worst["traceback"]
            print(f"{name:50s} exit {worst['exit']}  {worst['seconds']:5.2f} s (sending {worst['send_s']:.2f} s)  "
                  f"{worst['peak_mb']:6.1f} MB  {'answered cflib' if ok else 'NOT CLEAN'}  {worst['line'][28:120]}",
                  flush=True)
    if args.json:
        print(json.dumps({"load_avg_1min": os.getloadavg()[0], "rows": rows}))
    else:
        print(f"load average (1 min) at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()

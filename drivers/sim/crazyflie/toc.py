"""Log and parameter tables of contents of the simulated Crazyflie (CRTP.md §2.2, §4, §5).

Both TOCs are ordered lists of entries grouped by `group`; ids are the list positions. The CRC
is the firmware's: standard CRC-32 chained over every entry including the group start/stop
markers, `crc = crc32(le32(crc) + bytes([type]) + name)` (log.c:185-210, param_logic.c:236-261).
cflib caches a TOC by that CRC alone, so it must change whenever a table changes.

Log types (wire ids 1..8):  1 u8, 2 u16, 3 u32, 4 i8, 5 i16, 6 i32, 7 float, 8 FP16.
Param types (low nibble):   0x08 u8, 0x09 u16, 0x0A u32, 0x00 i8, 0x01 i16, 0x02 i32, 0x06 float;
flags 0x10 extended (persistent), 0x20 core, 0x40 read-only.

Holds the tables, their packing and `answer_toc_request` (TOC info and items, shared by the log
and the param port); what the log blocks and parameters do with them is in log.py, param.py.
"""
from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

LOG_FMT = {1: "<B", 2: "<H", 3: "<I", 4: "<b", 5: "<h", 6: "<i", 7: "<f", 8: "<e"}
LOG_SIZE = {k: struct.calcsize(v) for k, v in LOG_FMT.items()}
U8, U16, U32, I8, I16, I32, FLOAT, FP16 = 1, 2, 3, 4, 5, 6, 7, 8

P_U8, P_U16, P_U32, P_I8, P_I16, P_I32, P_FLOAT = 0x08, 0x09, 0x0A, 0x00, 0x01, 0x02, 0x06
PARAM_FMT = {P_U8: "<B", P_U16: "<H", P_U32: "<I", P_I8: "<b", P_I16: "<h", P_I32: "<i", P_FLOAT: "<f"}
EXTENDED, CORE, RO = 0x10, 0x20, 0x40
EXT_PERSISTENT = 0x01


@dataclass(frozen=True)
class LogVar:
    group: str
    name: str
    type: int


@dataclass(frozen=True)
class ParamDef:
    group: str
    name: str
    type: int          # type nibble | flags
    default: float

    @property
    def fmt(self) -> str:
        return PARAM_FMT[self.type & 0x0F]

    @property
    def read_only(self) -> bool:
        return bool(self.type & RO)

    @property
    def persistent(self) -> bool:
        return bool(self.type & EXTENDED)

    @property
    def is_float(self) -> bool:
        return (self.type & 0x0F) == P_FLOAT


def _log(group: str, *items: tuple[str, int]) -> list[LogVar]:
    return [LogVar(group, n, t) for n, t in items]


LOG_TOC: list[LogVar] = [
    *_log("stateEstimate", ("x", FLOAT), ("y", FLOAT), ("z", FLOAT), ("vx", FLOAT), ("vy", FLOAT),
          ("vz", FLOAT), ("ax", FLOAT), ("ay", FLOAT), ("az", FLOAT), ("roll", FLOAT),
          ("pitch", FLOAT), ("yaw", FLOAT), ("qx", FLOAT), ("qy", FLOAT), ("qz", FLOAT), ("qw", FLOAT)),
    *_log("stabilizer", ("roll", FLOAT), ("pitch", FLOAT), ("yaw", FLOAT), ("thrust", FLOAT)),
    *_log("pm", ("vbat", FLOAT), ("vbatMV", U16), ("state", I8), ("batteryLevel", U8)),
    *_log("radio", ("rssi", U8), ("isConnected", U8)),
    *_log("supervisor", ("info", U16), ("accNorm", FLOAT)),
    *_log("sys", ("canfly", U8), ("isFlying", U8), ("isTumbled", U8)),
    *_log("kalman", ("varPX", FLOAT), ("varPY", FLOAT), ("varPZ", FLOAT)),
    *_log("locSrv", ("x", FLOAT), ("y", FLOAT), ("z", FLOAT), ("qx", FLOAT), ("qy", FLOAT),
          ("qz", FLOAT), ("qw", FLOAT)),
    *_log("range", ("zrange", U16)),
    *_log("crtp", ("rxRate", U16), ("txRate", U16)),
]


def _par(group: str, *items: tuple[str, int, float]) -> list[ParamDef]:
    return [ParamDef(group, n, t, d) for n, t, d in items]


PARAM_TOC: list[ParamDef] = [
    # estimator/controller: 0 = auto; the firmware writes back the active type (CRTP.md §5)
    *_par("stabilizer", ("estimator", P_U8 | CORE, 1), ("controller", P_U8 | CORE, 1),
          ("stop", P_U8 | CORE, 0)),
    *_par("commander", ("enHighLevel", P_U8 | CORE, 1)),
    *_par("kalman", ("resetEstimation", P_U8 | CORE, 0), ("initialX", P_FLOAT | CORE, 0.0),
          ("initialY", P_FLOAT | CORE, 0.0), ("initialZ", P_FLOAT | CORE, 0.0),
          ("initialYaw", P_FLOAT | CORE, 0.0)),      # [m], [rad]: where a reset starts the estimate
    *_par("hlCommander", ("vtoff", P_FLOAT | CORE, 0.5), ("vland", P_FLOAT | CORE, 0.5),
          ("groupmask", P_U8, 0)),
    *_par("supervisor", ("prefltTimeout", P_U16 | EXTENDED, 30000), ("landedTimeout", P_U16 | EXTENDED, 3000),
          ("spinupTimeout", P_U16 | EXTENDED, 2000), ("tmblChckEn", P_U8 | EXTENDED, 1),
          ("crashDetectGs", P_FLOAT | EXTENDED, 0.0), ("infdmp", P_U8, 0)),
    *_par("locSrv", ("extPosStdDev", P_FLOAT | CORE, 0.01), ("extQuatStdDev", P_FLOAT | CORE, 4.5e-3)),
    *_par("pm", ("lowVoltage", P_FLOAT | CORE | EXTENDED, 3.2),
          ("criticalLowVoltage", P_FLOAT | CORE | EXTENDED, 3.0)),
    *_par("flightmode", ("stabModeRoll", P_U8 | CORE, 1), ("stabModePitch", P_U8 | CORE, 1),
          ("stabModeYaw", P_U8 | CORE, 0), ("althold", P_U8, 0), ("poshold", P_U8, 0), ("posSet", P_U8, 0)),
    # present so that cflib's basic parameter example runs unchanged
    *_par("pid_attitude", ("roll_kp", P_FLOAT, 6.0), ("roll_ki", P_FLOAT, 3.0), ("roll_kd", P_FLOAT, 0.0),
          ("pitch_kp", P_FLOAT, 6.0), ("pitch_ki", P_FLOAT, 3.0), ("pitch_kd", P_FLOAT, 0.0)),
    *_par("cpu", ("flash", P_U16 | RO | CORE, 1024), ("id0", P_U32 | RO, 0x53494D31)),
    *_par("deck", ("bcFlow2", P_U8 | CORE | RO, 0), ("bcLighthouse4", P_U8 | CORE | RO, 0)),
]


def _chain(crc: int, type_byte: int, name: str) -> int:
    return zlib.crc32(struct.pack("<I", crc) + bytes([type_byte]) + name.encode("ascii"))


def toc_crc(entries) -> int:
    """Firmware TOC CRC: group start marker 0x81 + group name, entries, stop marker 0x80 + stop_<group>."""
    crc = 0
    group = None
    for e in entries:
        if e.group != group:
            if group is not None:
                crc = _chain(crc, 0x80, f"stop_{group}")
            group = e.group
            crc = _chain(crc, 0x81, group)
        crc = _chain(crc, e.type, e.name)
    if group is not None:
        crc = _chain(crc, 0x80, f"stop_{group}")
    return crc


def toc_item(ident: int, entry) -> bytes:
    """TOC item reply payload: `02 <u16 id> <type> group\\0 name\\0` (≤ 30 bytes)."""
    body = struct.pack("<BHB", 2, ident, entry.type) + entry.group.encode() + b"\0" + entry.name.encode() + b"\0"
    assert len(body) <= 30, entry
    return body


def answer_toc_request(wire, port: int, p: bytes, entries, crc: int, kind: str, extra: bytes = b"") -> None:
    """Answer TOC info v2 (count, CRC, `extra`) or TOC item v2 on `port`, channel 0 (§2.2)."""
    if not p:
        return
    if p[0] == 0x03:                        # TOC info v2
        wire.send(port, 0, struct.pack("<BHI", 3, len(entries), crc) + extra)
    elif p[0] == 0x02 and len(p) >= 3:      # TOC item v2
        ident = struct.unpack("<H", p[1:3])[0]
        wire.count(f"{kind}_toc_item_requests")
        if ident < len(entries):
            wire.send(port, 0, toc_item(ident, entries[ident]))
        else:
            wire.send(port, 0, b"\x02")


def pack_log_value(fetch_type: int, value: float) -> bytes:
    """Firmware fetch conversion (log.c:577-705): float/FP16 as numbers, integers C-cast and truncated."""
    if fetch_type == FLOAT:
        return struct.pack("<f", float(value))
    if fetch_type == FP16:
        v = float(value)
        if not math.isfinite(v) or abs(v) > 65504.0:
            v = math.copysign(65504.0, v) if math.isfinite(v) else 0.0
        return struct.pack("<e", v)
    size = LOG_SIZE[fetch_type]
    iv = int(value) if math.isfinite(float(value)) else 0      # C cast: truncation toward zero
    return (iv & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


def pack_param_value(p: ParamDef, value: float) -> bytes:
    if p.is_float:
        return struct.pack(p.fmt, float(value))
    size = struct.calcsize(p.fmt)
    return (int(value) & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


LOG_CRC = toc_crc(LOG_TOC)
PARAM_CRC = toc_crc(PARAM_TOC)
assert LOG_CRC != PARAM_CRC  # cflib shares one cache keyed by CRC between the two TOCs
LOG_INDEX = {f"{v.group}.{v.name}": i for i, v in enumerate(LOG_TOC)}
PARAM_INDEX = {f"{p.group}.{p.name}": i for i, p in enumerate(PARAM_TOC)}

"""The analog FPV link as it degrades: what a 5.8 GHz analog video link does to the picture,
for the simulated camera (`drivers/sim/camera.py` applies it over sim-time fault intervals).

The chain modelled: camera -> composite video (NTSC: 525 lines at 29.97 Hz, 480 shown) -> FM
transmitter -> 5.8 GHz -> receiver (FM demodulation, video filter, colour decoder, its own
"no signal" screen) -> capture (YUYV on an EasyCap-class card, or the MJPEG a UVC receiver
encodes). Each fault kind is one way that chain fails; `strength` in (0, 1] says how badly.

| kind           | what the link shows                              | strength                          |
|----------------|--------------------------------------------------|-----------------------------------|
| `dropout`      | no frame at all (the capture lost it)            | probability a frame is lost       |
| `frozen`       | the receiver / capture repeats the picture it    | probability a frame is a repeat   |
|                | delivered last, bit for bit (frame-rate          | (1 = the picture is held)         |
|                | conversion of a USB receiver, a stalled driver)  |                                   |
| `snow`         | carrier lost: static over a faint picture        | static std 64 s grey levels       |
|                | (`snow_signal` of it left)                       |                                   |
| `weak`         | weak carrier: picture and static mixed, colour   | share of static r: (1-r) picture  |
|                | fading                                           | + r (grey + static std 64)        |
| `interference` | another carrier beating with ours: bands of      | two bands, each 20 s % of the     |
|                | static drifting over some rows, the rest good    | rows (s = 1: 40 % of the frame)   |
| `sync`         | vertical sync lost: the picture rolls (the       | roll 87 s rows a frame (the       |
|                | blanking interval a black bar) and the lines     | vertical oscillator 5 s Hz off),  |
|                | after the bar bend (horizontal lock recovering)  | bend 4 s % of the width           |
| `blue`/`black` | the receiver's own no-signal screen              | analog noise std 6 s of the AV    |
|                |                                                  | path to the capture (0 = exact)   |

On top of every frame, faulted or not: `mjpeg_quality` > 0 encodes and decodes it as JPEG, as
a UVC receiver's MJPEG stream arrives (chroma 4:2:0, 8x8 DCT blocks). Several kinds may be active
at once; they act in the order of the chain: static (snow, weak, interference), then sync, then
the receiver's screen (which replaces everything), then the capture's MJPEG.

Static. White Gaussian noise per line, low-passed along the line only (the video chain's
bandwidth), so it is smeared along lines and independent from line to line; luma to
`luma_bw_hz`, colour to `chroma_bw_hz`; each line also gets its own black-level offset (the
receiver's clamp on a noisy back porch: horizontal streaks). Demodulated FM noise actually rises
with frequency; it is kept flat within the band here, the harder case for a detector (the lower
its frequencies, the more static looks like texture). The std is the one seen after filtering.

Figures and where they come from:
- Line 63.56 us, of which 52.66 us active; ~20 lines of vertical sync per field (Nuts and
  Volts, Sept. 2018, p. 72, https://nutsvolts.texterity.com/nutsvolts/201809/?pg=72). A row
  of W pixels samples the active line at W / 52.66 us (720 px: 13.7 MHz, about BT.601's 13.5).
- 525 lines a frame, 480 shown, 45 in the vertical blanking interval
  (https://www.gfy.com/12292537-post27.html; 486 active of 525 in the Television Engineering
  Handbook quoted at https://usenet.trashworldnews.com/?thread=457731).
- Luma 4.2 MHz, the NTSC video band (US Army STP 11-25R13 sec. S-18, "video information must be
  compressed within the 4.2 MHz band"; simple notch decoders keep ~3 MHz of it,
  http://kramer.ru/training/glossary/?SECTION_ID=958&ELEMENT_ID=5934). Chroma: I 1.3 MHz,
  Q 0.4-0.6 MHz (Television Engineering Handbook, quoted in the usenet thread above).
- V-hold drift rolls the picture, H-hold drift tears it, a weak signal makes the sync separator
  miss pulses (https://ntsc-sync-lab.berrry.app). Weak FPV video: "colors are disappearing,
  frames are out of sync, view is snowy" (http://www.fpv.lt/lang/en/2010/04/).
- Interference: horizontal lines "that drift because the interfering frequency is slightly
  offset from your channel" (https://blog.uavmodel.com/fpv-video-signal-troubleshooting-
  breakup-patterns-multipathing-and-interference-diagnosis-2026/); WiFi on the channel gives
  horizontal lines (http://rcschim.blogspot.com/2011/12/videotipp-fpv-wissen-24ghz-video.html).
- Receivers' blue screens ("blueouts": https://blog.mpls-phone.com/2018/). Its colour is ours.
- Ours: static std 64 (full-scale confetti, as an AGC'd receiver shows it), roll speeds, band
  sizes, the MJPEG quality (no published figure for UVC receivers was found).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

KINDS = ("dropout", "frozen", "snow", "weak", "interference", "sync", "blue", "black")
LINK_KINDS = ("snow", "weak", "interference", "sync", "blue", "black")   # act on the picture

LINE_ACTIVE_S = 52.66e-6       # active part of an NTSC line (Nuts and Volts 2018)
LINES_TOTAL, LINES_SHOWN = 525, 480
LUMA_BW_HZ = 4.2e6             # NTSC video band
CHROMA_BW_HZ = 1.3e6           # NTSC I channel
STATIC_STD = 64.0              # ours: full-strength static [grey levels]
CHROMA_STATIC = 0.6            # ours: colour static relative to luma static
LINE_JITTER = 0.2              # ours: per-line black-level offset relative to the static std
ROLL_ROWS_PER_FRAME = 87.5     # 525 lines x 5 Hz / 30 Hz: the vertical oscillator 5 Hz off
BAR_LEVEL = 16.0               # blanking shows as black (BT.601 black level)
BLUE_BGR = (220, 40, 16)       # ours: a receiver's blue screen
BLACK_LEVEL = 16.0             # the receiver's black screen (BT.601 black)
SCREEN_NOISE_STD = 6.0         # ours: analog noise of the AV path at strength 1
BAND_SHARE = 0.2               # ours: each of the two interference bands at strength 1
BAND_EDGE_ROWS = 6             # ours: soft edge of a band [rows at 480 lines]


@dataclass(frozen=True)
class Fault:
    """A fault over capture times [t0_s, t1_s) (sim time). A command-line `KIND@T[:DUR]` maps
    to Fault(KIND, T, T + DUR or inf, default strength)."""
    kind: str
    t0_s: float
    t1_s: float
    strength: float = 1.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"fault: expected a kind among {', '.join(KINDS)}, got {self.kind!r}")
        if not self.t0_s < self.t1_s:
            raise ValueError(f"fault {self.kind}: expected t0_s < t1_s, got {self.t0_s} {self.t1_s}")
        if not 0.0 < self.strength <= 1.0:
            raise ValueError(f"fault {self.kind}: expected a strength in (0, 1], got {self.strength}")

    def covers(self, t_s: float) -> bool:
        return self.t0_s <= t_s < self.t1_s


@dataclass(frozen=True)
class LinkParams:
    luma_bw_hz: float = LUMA_BW_HZ
    chroma_bw_hz: float = CHROMA_BW_HZ
    snow_signal: float = 0.2       # share of the picture left under snow
    color: bool = False            # deliver BGR (a real capture does) instead of grey
    mjpeg_quality: int = 0         # 0 = raw (YUYV card); 1-100 = a UVC receiver's MJPEG


@dataclass(frozen=True)
class Truth:
    """What the link did to one delivered frame: what a gate ought to catch."""
    kinds: tuple[str, ...] = ()
    hit: bool = False                    # the frame is not a faithful picture (or part of it)
    hit_rows: np.ndarray | None = None   # (H,) bool when only some rows are hit


CLEAN = Truth()


def _line_kernel(sample_hz: float, bandwidth_hz: float) -> np.ndarray:
    """Gaussian along the line, -3 dB at the bandwidth: sigma = sqrt(ln 2) / (2 pi f_c) [px]."""
    sigma = math.sqrt(math.log(2.0)) / (2.0 * math.pi * min(0.5, bandwidth_hz / sample_hz))
    half = max(1, int(math.ceil(3.0 * sigma)))
    k = cv2.getGaussianKernel(2 * half + 1, sigma, cv2.CV_32F)
    return k / k.sum()


class AnalogLink:
    """Applies the active faults to rendered grey pictures; keeps each fault's state (roll
    phase, band positions) while it lasts. Deterministic for its generator."""

    def __init__(self, params: LinkParams, size_px: tuple[int, int], rng: np.random.Generator):
        self.params, self._rng = params, rng
        self.width_px, self.height_px = size_px
        sample_hz = self.width_px / LINE_ACTIVE_S
        self._k_luma = _line_kernel(sample_hz, params.luma_bw_hz)
        self._k_chroma = _line_kernel(sample_hz, params.chroma_bw_hz)
        self._one = np.ones((1, 1), np.float32)
        self._state: dict[str, dict] = {}

    def get_state(self) -> dict:
        """What transmitting advances (its generator, each fault's state): a process that
        transmitted in this link's place hands it back with `set_state` (sim_pipeline)."""
        return {"rng": self._rng.bit_generator.state, "faults": self._state}

    def set_state(self, state: dict) -> None:
        self._rng.bit_generator.state = state["rng"]
        self._state = state["faults"]

    # ---- the pieces ----------------------------------------------------------------------
    def _static(self, std: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Band-limited static: (luma (H, W), colour (H, W, 2) or None) float32, zero mean."""
        h, w = self.height_px, self.width_px
        n = self._rng.standard_normal((h, w), dtype=np.float32)
        y = cv2.sepFilter2D(n, -1, self._k_luma, self._one, borderType=cv2.BORDER_REFLECT)
        y *= std / float(np.sqrt((self._k_luma ** 2).sum()))
        y += self._rng.normal(0.0, LINE_JITTER * std, (h, 1)).astype(np.float32)
        if not self.params.color:
            return y, None
        n2 = self._rng.standard_normal((h, w, 2), dtype=np.float32)
        c = cv2.sepFilter2D(n2, -1, self._k_chroma, self._one, borderType=cv2.BORDER_REFLECT)
        c *= CHROMA_STATIC * std / float(np.sqrt((self._k_chroma ** 2).sum()))
        return y, c

    def _band_weights(self, s: float) -> np.ndarray:
        """(H,) share of static per row: two bands drifting at their own speed, soft edges."""
        h = self.height_px
        st = self._state.setdefault("interference", {})
        if "centre" not in st:
            st["centre"] = self._rng.uniform(0, h, 2)
            st["speed"] = self._rng.uniform(4, 24, 2) * self._rng.choice([-1.0, 1.0], 2) * h / LINES_SHOWN
        else:
            st["centre"] = (st["centre"] + st["speed"]) % h
        half = 0.5 * BAND_SHARE * s * h
        edge = BAND_EDGE_ROWS * h / LINES_SHOWN
        rows = np.arange(h, dtype=np.float64)
        wgt = np.zeros(h)
        for c in st["centre"]:
            d = np.abs((rows - c + h / 2) % h - h / 2)           # distance to the centre, wrapping
            wgt = np.maximum(wgt, np.clip((half + edge / 2 - d) / edge, 0.0, 1.0))
        return wgt

    def _roll(self, planes: list[np.ndarray], s: float) -> tuple[list[np.ndarray], bool]:
        """Vertical sync lost: display row i shows raster row (i + phase) mod 525-equivalent;
        the blanking rows are black; the lines after the bar bend sideways. Hit: the picture
        is off by 2 rows or more (1 row is within the front end's RANSAC threshold)."""
        h, w = self.height_px, self.width_px
        total = int(round(h * LINES_TOTAL / LINES_SHOWN))
        vbi = total - h
        st = self._state.setdefault("sync", {})
        speed = max(1, int(round(s * ROLL_ROWS_PER_FRAME * h / LINES_SHOWN)))
        if "phase" not in st:
            st["phase"] = int(self._rng.integers(vbi, total - vbi))
        else:
            st["phase"] = (st["phase"] + speed) % total
        idx = (np.arange(h) + st["phase"]) % total
        amp_px, tau_rows = 0.04 * s * w, 0.04 * h
        out = []
        for k, p in enumerate(planes):
            bar_value = BAR_LEVEL if k == 0 else 0.0
            bar = np.full((vbi,) + p.shape[1:], bar_value, np.float32)
            shown = np.concatenate([p, bar])[idx]
            for i in np.nonzero(idx < 4 * tau_rows)[0]:         # flagging after the vertical retrace
                dx = int(round(amp_px * math.exp(-idx[i] / tau_rows)))
                if dx:
                    shown[i] = np.roll(shown[i], dx, axis=0)
                    shown[i, :dx] = bar_value
            out.append(shown)
        displaced = min(st["phase"], total - st["phase"])      # rows the picture is off by
        return out, displaced >= 2

    # ---- the whole link ------------------------------------------------------------------
    def transmit(self, gray: np.ndarray, active: dict[str, float]) -> tuple[np.ndarray, Truth]:
        """One rendered H x W uint8 picture through the link with the active link faults
        (kind -> strength). Returns the delivered image (grey, or BGR with `color`) and the truth."""
        p = self.params
        for kind in list(self._state):
            if kind not in active:                    # a fault's state lasts as long as the fault
                del self._state[kind]
        kinds = tuple(k for k in LINK_KINDS if k in active)
        if not kinds:
            return self._capture(gray, None), CLEAN
        y = gray.astype(np.float32)
        c = np.zeros(y.shape + (2,), np.float32) if p.color else None
        hit_rows = None
        if "snow" in active or "interference" in active:
            if "snow" in active:                           # static over the whole picture
                mix, std = np.ones(self.height_px, np.float32), STATIC_STD * active["snow"]
            else:                                          # static in bands of rows
                mix, std = self._band_weights(active["interference"]).astype(np.float32), STATIC_STD
                hit_rows = mix >= 0.5
            ny, nc = self._static(std)
            a, m = p.snow_signal, mix[:, None]
            y = (1.0 - m) * y + m * (a * y + (1.0 - a) * 128.0 + ny)
            if c is not None:
                c = (1.0 - m[..., None]) * c + m[..., None] * (a * c + nc)
        if "weak" in active:                               # the whole picture mixed with static
            r = active["weak"]
            wy, wc = self._static(STATIC_STD)
            y = (1.0 - r) * y + r * (128.0 + wy)
            if c is not None:
                c = (1.0 - r) * c + r * wc
        rolled = False
        if "sync" in active:
            planes, rolled = self._roll([y] + ([c] if c is not None else []), active["sync"])
            y, c = planes[0], (planes[1] if c is not None else None)
        for screen in ("blue", "black"):
            if screen in active:
                y, c = self._screen(screen, active[screen])
        whole = rolled or any(k in active for k in ("snow", "weak", "blue", "black"))
        if whole or hit_rows is None:
            hit, hit_rows = whole, None
        else:
            hit = bool(hit_rows.any())
        return self._capture(y, c), Truth(kinds, hit, hit_rows)

    def _screen(self, kind: str, s: float) -> tuple[np.ndarray, np.ndarray | None]:
        h, w = self.height_px, self.width_px
        if kind == "blue":
            ycc = cv2.cvtColor(np.array([[BLUE_BGR]], np.uint8), cv2.COLOR_BGR2YCrCb)[0, 0].astype(np.float32)
        else:
            ycc = np.array([BLACK_LEVEL, 128.0, 128.0], np.float32)
        y = np.full((h, w), ycc[0], np.float32)
        y += self._rng.normal(0.0, SCREEN_NOISE_STD * s, (h, w)).astype(np.float32)
        c = None
        if self.params.color:
            c = np.empty((h, w, 2), np.float32)
            c[..., 0], c[..., 1] = ycc[1] - 128.0, ycc[2] - 128.0
        return y, c

    def _capture(self, y: np.ndarray, c: np.ndarray | None) -> np.ndarray:
        """The receiver's output as the PC gets it: clipped to 8 bits, BGR when in colour, then
        the UVC receiver's MJPEG."""
        p = self.params
        y8 = y if y.dtype == np.uint8 else np.clip(y, 0, 255).astype(np.uint8)
        if p.color:
            if c is None:
                img = cv2.cvtColor(y8, cv2.COLOR_GRAY2BGR)
            else:
                cc = np.clip(c + 128.0, 0, 255).astype(np.uint8)
                img = cv2.cvtColor(cv2.merge([y8, cc[..., 0], cc[..., 1]]), cv2.COLOR_YCrCb2BGR)
        else:
            img = y8
        if p.mjpeg_quality > 0:
            img = mjpeg(img, p.mjpeg_quality)
        return img


def mjpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """Encode and decode one frame as JPEG (what an MJPEG stream delivers)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)

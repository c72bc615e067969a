"""Hostile files (issue 15): every worst input named in the issue is refused by the real command
with exit 2 and one line, no traceback, within a hang bound and 300 MB (ru_maxrss of a fresh
process); and the bounded YAML reader itself, in-process."""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import pytest

from bounded_run import run_cli
from groundstation.config import ConfigError, load_config, load_yaml_file, quote
from groundstation.yamlfile import MAX_YAML_BYTES, MAX_YAML_DEPTH, MAX_YAML_NODES
from groundstation.mission import load_mission
from hostile_inputs import bomb

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "configs" / "missions" / "paper_plain_strip.yaml"
WORLD = ROOT / "configs" / "worlds" / "paper_plain_strip.yaml"



def write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


def tiny_png_declaring(width: int, height: int) -> bytes:
    """A PNG of a few bytes whose header declares width x height pixels (a decompression bomb)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")


# ---- the configuration, through a command -----------------------------------------------------
CONFIGS = {
    "alias bomb under a number key": lambda: f"apf:\n  lam: {bomb()}\n",
    "5000 open brackets": lambda: "[" * 5000 + "\n",
    "3000-level flow mapping": lambda: "apf: " + "{a: " * 3000 + "1" + "}" * 3000 + "\n",
    "3000-level block mapping": lambda: "".join(" " * i + f"k{i}:\n" for i in range(3000)),
    "5 MB list": lambda: "apf:\n  lam: [" + ",".join(["1"] * 2_500_000) + "]\n",
    "500 000 values within the size cap": lambda: "apf:\n  lam: [" + ",".join(["1"] * 500_000) + "]\n",
    "python tag": lambda: "apf: !!python/object/apply:os.system ['echo pwned']\n",
}


@pytest.mark.parametrize("name", list(CONFIGS), ids=list(CONFIGS))
def test_hostile_configuration_is_refused_by_the_command(tmp_path, name):
    path = write(tmp_path, "c.yaml", CONFIGS[name]())
    r = run_cli(["sim-crazyflie", "--config", path, "--port", "0"])
    assert r.refused_cleanly(), (r, name)
    assert str(path) in r.stderr
    assert len(r.stderr) < 300                      # the value is never printed in full


def test_fifty_megabyte_configuration_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "big.yaml"
    with open(path, "wb") as f:
        f.truncate(50_000_000)                      # 50 MB of NUL bytes
    r = run_cli(["sim-crazyflie", "--config", path, "--port", "0"])
    assert r.refused_cleanly(), r
    assert "too large for a configuration file (50.0 MB" in r.stderr


def test_alias_bomb_in_a_world_through_sim_crazyflie(tmp_path):
    path = write(tmp_path, "w.yaml", f"start: {bomb()}\n")
    r = run_cli(["sim-crazyflie", "--world", path, "--port", "0"])
    assert r.refused_cleanly(), r


def test_alias_bomb_in_a_mission_through_sim(tmp_path):
    path = write(tmp_path, "m.yaml", f"name: {bomb()}\n")
    r = run_cli(["sim", "--world", WORLD, "--mission", path, "--out", tmp_path / "out"])
    assert r.refused_cleanly(), r
    assert not (tmp_path / "out").exists()


# ---- procedural worlds, through `sim` --------------------------------------------------------
FLOOR = "  size_m: [14, 8]\n  resolution: 0.005\n"


def world(floor: str = FLOOR, patch: str | None = None) -> str:
    patches = f"  patches:\n    - {patch}\n" if patch else ""
    return f"floor:\n{floor}{patches}start: [1, 1, 0]\n"


WORLDS = {   # name: (world text, what the one line names)
    "wood scale_m 1e-9 (a 7.8e18-step loop)": (world(patch="{texture: wood, rect: [0, 0, 2, 2], scale_m: 1.0e-9}"),
                                               "floor.patches[0].scale_m: expected a number in [0.02, 150] for wood"),
    "gravel scale_m 50 (2 GB)": (world(patch="{texture: gravel, rect: [0, 0, 2, 2], scale_m: 50}"),
                                 "floor.patches[0].scale_m: expected a number in [0.005, 1.667] for gravel"),
    "gravel scale_m 1000 (44 GB asked)": (world(patch="{texture: gravel, rect: [0, 0, 2, 2], scale_m: 1000}"),
                                          "floor.patches[0].scale_m"),
    "noise scale_m 1e12": (world(patch="{texture: noise, rect: [0, 0, 2, 2], scale_m: 1.0e12}"),
                           "floor.patches[0].scale_m"),
    "30000 px a side": (world("  size_m: [150, 150]\n  resolution: 0.005\n"), "floor.size_m"),
    "rotated patch over 140 m": (world("  size_m: [140, 20]\n  resolution: 0.02\n",
                                       "{texture: wood, rect: [0, 0, 140, 20], angle_deg: 30}"),
                                 "floor.patches[0]: a wood patch of 7000x1000 px rotated by 30 deg"),
    "rotated patch over the whole floor": (world(patch="{texture: brick, rect: [0, 0, 14, 8], angle_deg: 10}"),
                                           "needs about"),
    "resolution 1e-320 (OverflowError)": (world("  size_m: [14, 8]\n  resolution: 1.0e-320\n"),
                                          "floor.resolution: expected a number in [0.0001, 1.0]"),
    "non-finite size": (world("  size_m: [14, .nan]\n  resolution: 0.005\n"), "floor.size_m"),
    "infinite coordinate": (world(patch="{texture: plain, circle: [1, 1, .inf]}"), "floor.patches[0].circle"),
    "polyline zigzag (hours of pixel tests)": (
        world(patch="{texture: gravel, width_m: 1, polyline: ["
              + ",".join(f"[{0 if i % 2 else 14}, {i % 9}]" for i in range(2000)) + "]}"),
        "floor.patches[0].polyline: drawing it takes"),
}


@pytest.mark.parametrize("name", list(WORLDS), ids=list(WORLDS))
def test_hostile_world_is_refused_by_sim(tmp_path, name):
    text, names = WORLDS[name]
    path = write(tmp_path, "w.yaml", text)
    r = run_cli(["sim", "--world", path, "--mission", MISSION, "--out", tmp_path / "out"])
    assert r.refused_cleanly(), (r, name)
    assert names in r.stderr, r.stderr


def test_picture_declaring_gigapixels_is_refused_before_decoding(tmp_path):
    write(tmp_path, "floor.png", tiny_png_declaring(60000, 60000))
    path = write(tmp_path, "w.yaml", "floor: {image: floor.png, resolution: 0.005}\nstart: [1, 1, 0]\n")
    r = run_cli(["sim", "--world", path, "--mission", MISSION, "--out", tmp_path / "out"])
    assert r.refused_cleanly(), r
    assert "floor.image: picture" in r.stderr and "60000x60000 px" in r.stderr


# ---- the reader itself, in-process -------------------------------------------------------------
def test_limits_are_far_above_the_shipped_files():
    """The cap is generous: every shipped file (the commented default.yaml is the largest, ~25 kB)
    is a small fraction of it."""
    for p in list((ROOT / "configs").rglob("*.yaml")):
        assert p.stat().st_size < MAX_YAML_BYTES / 20, p
        load_yaml_file(p)


def test_yaml_1_2_floats_are_numbers(tmp_path):
    cfg = load_config(write(tmp_path, "c.yaml", "apf:\n  lam: 1e-9\n  r_px: 1.0e3\n  s_px: .5e3\n"))
    assert (cfg["apf"]["lam"], cfg["apf"]["r_px"], cfg["apf"]["s_px"]) == (1e-9, 1000.0, 500.0)
    assert load_yaml_file(write(tmp_path, "d.yaml", "[1.0e308, -2E+2, 1e400, 1_000e-3, 12, 0x1F, '1e3']")) == \
        [1e308, -200.0, float("inf"), 1.0, 12, 31, "1e3"]


def test_anchors_and_merge_keys_stay_usable(tmp_path):
    data = load_yaml_file(write(tmp_path, "a.yaml", "base: &b {x: 1, y: 2}\nother:\n  <<: *b\n  y: 3\n"))
    assert data == {"base": {"x": 1, "y": 2}, "other": {"x": 1, "y": 3}}


@pytest.mark.parametrize("text, match", [
    (bomb(), f"more than {MAX_YAML_NODES} values"),
    ("a: &a [*a]\n", "alias \\*a refers to a value that contains it"),
    ("[" * (MAX_YAML_DEPTH + 1) + "]" * (MAX_YAML_DEPTH + 1), f"nested deeper than {MAX_YAML_DEPTH} levels"),
    ("x: !!binary aGVsbG8=\n", "tag !!binary is not allowed"),
    ("x: !custom 3\n", "tag !custom is not allowed"),
    ("x: 2001-13-45\n", "a value cannot be read \\(month must be in 1..12\\)"),
    ("x: " + "1" * 5000 + "\n", "a value cannot be read"),
    ("x: 0b_\n", "a value cannot be read"),
    ("a: 1\n---\nb: 2\n", "not valid YAML at line 2, column 1: expected a single document in the stream; but found another"),
    ("x: *nowhere\n", "found undefined alias"),
    ("a: &x 1\nb: &x 2\n", "not valid YAML at line 2, column 4: found duplicate anchor 'x'"),
])
def test_refusals_are_one_line_naming_the_file(tmp_path, text, match):
    path = write(tmp_path, "y.yaml", text)
    with pytest.raises(ConfigError, match=match) as err:
        load_yaml_file(path)
    assert str(err.value).startswith(f"{path}: ") and "\n" not in str(err.value)


def test_not_utf8_directory_and_unreadable(tmp_path):
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        load_yaml_file(write(tmp_path, "b.yaml", b"apf: \xff\xfe\n"))
    with pytest.raises(ConfigError, match="is a directory"):
        load_yaml_file(tmp_path)


def test_aliases_within_bounds_still_load(tmp_path):
    text = bomb(5)                                   # 9^5 = 59 049 strings, within the bound
    assert len(load_yaml_file(write(tmp_path, "ok.yaml", text))) == 5


def test_big_scalars_are_quoted_as_a_short_prefix(tmp_path):
    text = "apf:\n  lam: '" + "x" * 900_000 + "'\n"
    with pytest.raises(ConfigError) as err:
        load_config(write(tmp_path, "c.yaml", text))
    assert "apf.lam: expected a number, got a string ('xxx" in str(err.value) and len(str(err.value)) < 250
    huge_key = "k" * 500_000
    with pytest.raises(ConfigError) as err:
        load_config(write(tmp_path, "d.yaml", f"apf:\n  ? {huge_key}\n  : 1\n"))
    assert "unknown key" in str(err.value) and len(str(err.value)) < 400
    with pytest.raises(ConfigError) as err:
        load_mission(write(tmp_path, "m.yaml", f"name: crossing\nwaypoints: [{bomb(5)}]\n"))
    assert len(str(err.value)) < 250


def test_quote_never_builds_the_whole_text():
    a = ["lol"] * 9
    for _ in range(12):                              # 9^12 = 2.8e11 strings if printed
        a = [a] * 9
    text = quote(a)
    assert len(text) <= 60 and text.startswith("[[[")
    assert quote("x" * 10_000, 20, repr_=False) == "x" * 17 + "..."


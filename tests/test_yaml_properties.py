"""Property-based: random YAML documents (anchors and aliases, cycles, deep nesting, huge scalars,
odd tags and scalar forms, random types under every key) fed to the configuration, mission and
world loaders. Each document is accepted or refused with one ConfigError line naming the file,
never another exception, within a hang bound and a memory bound (tracemalloc's peak).

Derandomized (the same examples on every run) and few examples, so the suite stays fast.
"""
from __future__ import annotations

import json
import tempfile
import time
import tracemalloc
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.sim.world import load_world
from groundstation.config import DEFAULTS_PATH, ConfigError, load_config, load_yaml_file
from groundstation.yamlfile import MAX_YAML_BYTES
from groundstation.mission import load_mission

HANG_S = 10.0                       # per document: catches a hang on a loaded CI box, not slowness
REFUSED_PEAK_MB = 300.0             # refusing costs no more than this
ACCEPTED_PEAK_MB = 700.0            # a legal world may be large (drivers/sim/world.py MAX_WORK_BYTES)
SETTINGS = settings(max_examples=50, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ---- documents -----------------------------------------------------------------------------------
ODD_SCALARS = ["1e-9", "1.0e308", "1e400", "-1e400", ".nan", ".inf", "-.inf", "1.0e-320", "0x1F", "0o17", "0b_",
               "0x_", "1_000", "1:20", "2001-13-45", "2024-01-01", "2024-01-01T10:00:00Z", "~", "null", "yes",
               "no", "on", "true", "False", "''", '"\\0"', '"\\x00abc"', "'\\u0000'", "!!binary aGVsbG8=",
               "!!binary zz", "!!python/object/apply:os.system ['true']", "!!python/name:os.system",
               "!custom 3", "!!str 12", "!!int 12", "!!float 1", "!!int x", "!!float x", "!!timestamp 2001-01-01",
               "!!set {a, b}", "!!omap [a: 1]", "-1", "0", "1", "3", "0.5", "100000", "65536", "1" * 5000,
               "-" * 3, "*", "&", "|", "%", "@", "`", '"unterminated', "[1, 2", "{a: 1", ": x", "- x"]


def scalar() -> st.SearchStrategy[str]:
    return st.one_of(
        st.sampled_from(ODD_SCALARS),
        st.integers(-2**70, 2**70).map(str),
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.text(max_size=12).map(json.dumps),
        st.integers(1, 1_200_000).map(lambda n: '"' + "x" * n + '"'),        # some over the size cap
    )


# A node is ("s", text) | ("seq", [nodes], anchor?) | ("map", [(key, node)], anchor?) | ("alias", k)
def nodes(keys: list[str]) -> st.SearchStrategy:
    leaf = st.one_of(scalar().map(lambda s: ("s", s)), st.integers(0, 30).map(lambda k: ("alias", k)))
    key = st.one_of(st.sampled_from(keys), scalar())
    return st.recursive(
        leaf,
        lambda kids: st.one_of(
            st.tuples(st.just("seq"), st.lists(kids, max_size=6), st.booleans()),
            st.tuples(st.just("map"), st.lists(st.tuples(key, kids), max_size=5), st.booleans())),
        max_leaves=25)


def render(node, anchors: list[str] | None = None) -> str:
    """Flow-style YAML text of a node; anchored collections become &aN, aliases refer to any
    anchor opened so far (an enclosing one makes a cycle, which the loader must refuse)."""
    anchors = [] if anchors is None else anchors
    kind = node[0]
    if kind == "s":
        return node[1]
    if kind == "alias":
        return f"*{anchors[node[1] % len(anchors)]}" if anchors else "1"
    prefix = ""
    if node[2]:
        anchors.append(f"a{len(anchors)}")
        prefix = f"&{anchors[-1]} "
    if kind == "seq":
        return prefix + "[" + ", ".join(render(c, anchors) for c in node[1]) + "]"
    return prefix + "{" + ", ".join(f"? {k} : {render(v, anchors)}" for k, v in node[1]) + "}"


def bomb(levels: int, fanout: int) -> str:
    parts = ["&l0 [" + ", ".join(["lol"] * fanout) + "]"]
    for k in range(1, levels):
        parts.append(f"&l{k} [" + ", ".join([f"*l{k - 1}"] * fanout) + "]")
    return "[" + ", ".join(parts) + "]"


def values(keys: list[str]) -> st.SearchStrategy[str]:
    """Any value a hostile or careless file could hold at one key."""
    number = st.floats(-1.0, 20.0).map(repr)
    return st.one_of(
        number,                                                         # often legal: deeper checks run
        st.lists(number, min_size=1, max_size=5).map(lambda xs: "[" + ", ".join(xs) + "]"),
        st.lists(st.lists(number, min_size=2, max_size=2), min_size=1, max_size=6).map(
            lambda ps: "[" + ", ".join("[" + ", ".join(p) + "]" for p in ps) + "]"),
        nodes(keys).map(render),
        st.tuples(st.integers(1, 12), st.integers(1, 12)).map(lambda t: bomb(*t)),
        st.integers(1, 400).map(lambda n: "[" * n + "1" + "]" * n),
        st.integers(1, 400).map(lambda n: "{a: " * n + "1" + "}" * n),
    )


def flat_keys(data: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in data.items():
        dotted = f"{prefix}.{k}" if prefix else k
        out += flat_keys(v, dotted) if isinstance(v, dict) else [dotted]
    return out


CONFIG_KEYS = flat_keys(load_yaml_file(DEFAULTS_PATH))
MISSION = {"name": "m", "altitude_m": "1.0", "speed_mps": "0.4", "arrival_radius_m": "0.15",
           "waypoints": "[[1.0, 1.0], [1.5, 1.2]]", "geofence": "[0, 0, 2, 2]", "timeout_s": "60"}
WORLD = {"name": "w", "seed": "3", "floor.size_m": "[2.0, 1.5]", "floor.resolution": "0.01",
         "floor.origin": "[0, 0]", "floor.base": "{gray: 150, texture: 1.5, scale_m: 0.25}",
         "floor.patches": "[{texture: gravel, rect: [0.2, 0.2, 1.0, 1.0]}, "
                          "{texture: wood, polygon: [[1, 0], [2, 0], [1.5, 1.4]], angle_deg: 20}, "
                          "{texture: brick, polyline: [[0, 1], [2, 1]], width_m: 0.3}]",
         "start": "[1.0, 0.7, 0.0]", "goal": "[1.8, 0.7]"}
PATCH_KEYS = ["texture", "rect", "circle", "polygon", "polyline", "width_m", "gray", "contrast", "scale_m",
              "angle_deg", "seed", "image"]


def document(fields: dict[str, str]) -> str:
    """Nested flow mapping text from dotted keys -> YAML value text."""
    tree: dict = {}
    for dotted, value in fields.items():
        *path, last = dotted.split(".")
        node = tree
        for part in path:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                break
        else:
            node[last] = value

    def text(node) -> str:
        return node if isinstance(node, str) else "{" + ", ".join(f"? {k} : {text(v)}" for k, v in node.items()) + "}"
    return text(tree) + "\n"


def check(loader, text: str) -> None:
    """Accepted, or one ConfigError line naming the file; never anything else; within the bounds."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "doc.yaml"
        path.write_text(text)
        tracemalloc.start()
        t0 = time.monotonic()
        try:
            loader(path)
            accepted, message = True, ""
        except ConfigError as exc:
            accepted, message = False, str(exc)
        finally:
            seconds = time.monotonic() - t0
            peak_mb = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
    assert seconds < HANG_S, (seconds, text[:200])
    if accepted:
        assert len(text.encode()) <= MAX_YAML_BYTES and peak_mb < ACCEPTED_PEAK_MB, (peak_mb, text[:200])
    else:
        assert message.startswith(f"{path}: ") and "\n" not in message and len(message) < 600, message[:1000]
        assert peak_mb < REFUSED_PEAK_MB, (peak_mb, message)


# ---- the properties --------------------------------------------------------------------------------
@SETTINGS
@given(fields=st.dictionaries(st.sampled_from(CONFIG_KEYS), values(CONFIG_KEYS), min_size=1, max_size=3))
def test_random_configuration_values(fields):
    check(load_config, document(fields))


@SETTINGS
@given(node=nodes(CONFIG_KEYS + ["apf", "link", "camera"]))
def test_random_configuration_documents(node):
    check(load_config, render(node) + "\n")


@SETTINGS
@given(replace=st.dictionaries(st.sampled_from(sorted(MISSION) + ["extra"]), values(sorted(MISSION)), max_size=3),
       drop=st.sets(st.sampled_from(sorted(MISSION)), max_size=2))
def test_random_mission_files(replace, drop):
    fields = {k: v for k, v in MISSION.items() if k not in drop}
    fields.update(replace)
    check(load_mission, document(fields))


@SETTINGS
@given(replace=st.dictionaries(st.sampled_from(sorted(WORLD)), values(sorted(WORLD) + PATCH_KEYS), max_size=2),
       patch=st.dictionaries(st.sampled_from(PATCH_KEYS), values(PATCH_KEYS), max_size=3))
def test_random_world_files(replace, patch):
    fields = dict(WORLD)
    fields.update(replace)
    if patch:
        base = {"texture": "noise", "rect": "[0.1, 0.1, 0.9, 0.6]"}
        base.update(patch)
        fields["floor.patches"] = "[" + document(base).strip() + "]"
    check(load_world, document(fields))


EXTREMES = [0.0, -0.0, 1e-320, 1e-9, 1e-4, 0.003, 0.005, 0.02, 0.5, 1.0, 3.0, 360.0, 1e5, 1e5 + 1, 1e300, -1e300,
            float("nan"), float("inf"), 2**63, 30000.0]


@SETTINGS
@given(data=st.data())
def test_random_numeric_worlds(data):
    """Well-typed worlds with numbers from the plausible to the extreme: the bounds and the cost
    model decide, and what they accept is generated within the bounds."""
    plausible = st.floats(0.0, 10.0)
    num = st.one_of(plausible, plausible, plausible, st.sampled_from(EXTREMES))     # 3:1 plausible
    pt = st.lists(num, min_size=2, max_size=2)
    shape = st.one_of(
        st.tuples(st.just("rect"), st.lists(num, min_size=4, max_size=4)),
        st.tuples(st.just("circle"), st.lists(num, min_size=3, max_size=3)),
        st.tuples(st.just("polygon"), st.lists(pt, min_size=3, max_size=12)),
        st.tuples(st.just("polyline"), st.lists(pt, min_size=2, max_size=6)))
    patches = []
    for _ in range(data.draw(st.integers(0, 3))):
        key, geom = data.draw(shape)
        p = {"texture": data.draw(st.sampled_from(["plain", "gravel", "brick", "wood", "tiles", "carpet", "noise",
                                                   "checker"])), key: geom}
        for opt in data.draw(st.sets(st.sampled_from(["scale_m", "angle_deg", "gray", "contrast", "width_m"]))):
            p[opt] = data.draw(num)
        if key == "polyline":
            p.setdefault("width_m", data.draw(num))
        patches.append(p)
    world = {"seed": data.draw(st.integers(0, 2**64)),           # >= 2**63 is refused
             "floor": {"size_m": data.draw(st.lists(st.one_of(st.floats(0.1, 12.0), st.floats(0.1, 12.0), num),
                                                    min_size=2, max_size=2)),
                       "resolution": data.draw(st.one_of(st.sampled_from([0.005, 0.01, 0.02, 0.05]),
                                                         st.floats(0.002, 0.05), st.sampled_from(EXTREMES))),
                       "base": {"scale_m": data.draw(st.one_of(st.floats(0.01, 1.0), num))}, "patches": patches},
             "start": [1.0, 1.0, 0.0]}
    check(load_world, json.dumps(world).replace("NaN", ".nan").replace("Infinity", ".inf") + "\n")

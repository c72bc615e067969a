"""Sweep specifications: a YAML file -> the list of seeded runs it describes.

A spec is the product worlds x methods x states x parameter values x seeds, once (top-level
keys) or per experiment (`experiments:`, each inheriting the top-level keys it does not set):

    name: lambda_and_theta                # titles (default: the file name)
    seeds: 5                              # 5 seeds from first_seed, or a list [0, 4, 9]
    first_seed: 0
    state: mocap                          # mocap | vo, or a list of both (an axis)
    config: {sim: {timeout_s: 60.0}}      # merged over the configuration (like --config)
    worlds: [paper_plain_strip, my/worlds/hall.yaml]   # configs/worlds/NAME.yaml (the mission:
                                          # configs/missions/NAME.yaml), a path (mission: the same
                                          # name in ../missions beside it, else in configs/missions),
                                          # or {world: FILE, mission: FILE, name: N}
    methods: [passive, active, autotune,  # built-in modes (cli/_modes.py), or a named variant:
              {name: global, mode: active, set: {frontend.selection: global}}]
    parameters:                           # axes: dotted configuration key -> values
      apf.lam: [0.3, 0.4, 0.5]
    experiments:                          # optional
      - {name: e1, worlds: [paper_gap], state: vo}

Per run the configuration is: defaults (+ --config) <- spec `config` <- experiment `config` <-
the method's mode <- its `set` <- the parameter values; every value is checked like a
configuration file's (groundstation/config.py). Paths in a spec are relative to the spec file.
Any mistake (unknown key, empty axis, a world or mission that does not exist, a bad value) is
one `ConfigError` line naming the file and the key: `groundstation sweep` exits 2 on it.

A run's `id` names its result folder: the experiment, the axes that vary within it, the seed
(`e3_lambda__apf.lam=0.3__s0002`); `fingerprint` hashes what decides its result (effective
configuration, world and mission files, state, seed), so a result on disk is reused only if it
came from the very same run.
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from groundstation.cli._modes import apply_mode
from groundstation.config import DEFAULTS_PATH, ConfigError, load_yaml_file, merge_over, quote

CONFIGS = DEFAULTS_PATH.parent
SHARED_KEYS = ("seeds", "first_seed", "state", "config", "worlds", "methods", "parameters")
TOP_KEYS = ("name", "description", *SHARED_KEYS, "experiments")
EXPERIMENT_KEYS = ("name", "label", *SHARED_KEYS)
METHOD_KEYS = ("name", "mode", "set")
WORLD_KEYS = ("name", "world", "mission")
MODES = ("passive", "active", "autotune")
STATES = ("mocap", "vo")
MAX_SEEDS = 10_000
SEED_MAX = 2**32 - 1
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,79}$")


@dataclass
class Run:
    """One seeded run of a sweep."""
    id: str
    experiment: str
    label: str
    world: str                          # the world's name (tables)
    world_path: str                     # absolute
    mission_path: str                   # absolute
    method: str
    state: str
    params: tuple[tuple[str, Any], ...]     # the swept values, in the spec's order
    seed: int
    cfg: dict = field(repr=False)

    @property
    def cell(self) -> tuple:
        """What the run is a trial of: everything but the seed."""
        return (self.experiment, self.world, self.method, self.state, self.params)

    def fingerprint(self) -> str:
        h = hashlib.sha256()
        for path in (self.world_path, self.mission_path):
            h.update(Path(path).read_bytes())
        h.update(json.dumps({"cfg": self.cfg, "state": self.state, "seed": self.seed}, sort_keys=True,
                            default=str).encode())
        return h.hexdigest()[:20]

    def describe(self) -> dict:
        return {"id": self.id, "experiment": self.experiment, "label": self.label, "world": self.world,
                "method": self.method, "state": self.state, "params": dict(self.params), "seed": self.seed}


@dataclass
class Spec:
    path: Path
    name: str
    description: str
    runs: list[Run]
    experiments: list[str]              # in the spec's order
    parameters: list[str]               # every swept key, in order of appearance


# ---- reading -----------------------------------------------------------------------------------
class _Where:
    """The file and the key path being read, for one-line messages."""

    def __init__(self, path: Path, key: str = ""):
        self.path, self.key = path, key

    def __truediv__(self, part) -> "_Where":
        part = f"[{part}]" if isinstance(part, int) else str(part)
        sep = "" if not self.key or part.startswith("[") else "."
        return _Where(self.path, f"{self.key}{sep}{part}")

    def error(self, what: str) -> ConfigError:
        return ConfigError(f"{self.path}: {self.key or 'top level'}: {what}")


def _mapping(x, where: _Where, keys: tuple[str, ...]) -> dict:
    if not isinstance(x, dict):
        raise where.error(f"expected a mapping, got {_kind(x)}")
    for k in x:
        if k not in keys:
            raise (where / str(k)).error(f"unknown key (expected one of: {', '.join(keys)})")
    return x


def _kind(x) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a mapping", type(None): "nothing"}.get(type(x), type(x).__name__)


def _axis(x, where: _Where) -> list:
    """A non-empty list of distinct values (a scalar is a one-value axis)."""
    values = x if isinstance(x, list) else [x]
    if not values:
        raise where.error("empty axis (expected at least one value)")
    seen = []
    for i, v in enumerate(values):
        key = json.dumps(v, sort_keys=True, default=str)
        if key in seen:
            raise (where / i).error(f"{quote(v)} appears twice")
        seen.append(key)
    return values


def _name(x, where: _Where) -> str:
    if not isinstance(x, str) or not NAME_RE.match(x):
        raise where.error(f"expected a name of letters, digits and _ . + - (at most 80), got {quote(x)}")
    return x


def _seeds(x, first, where: _Where) -> list[int]:
    first_seed = 0 if first is None else first
    if isinstance(x, bool) or not isinstance(x, (int, list)):
        raise where.error(f"expected a number of seeds or a list of seeds, got {_kind(x)}")
    if isinstance(x, int):
        if not 1 <= x <= MAX_SEEDS:
            raise where.error(f"expected a number of seeds in [1, {MAX_SEEDS}], got {x}")
        seeds = list(range(first_seed, first_seed + x))
    else:
        seeds = _axis(x, where)
        if len(seeds) > MAX_SEEDS:
            raise where.error(f"expected at most {MAX_SEEDS} seeds, got {len(seeds)}")
    for i, s in enumerate(seeds):
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= SEED_MAX:
            raise (where / i).error(f"expected a seed in [0, {SEED_MAX}], got {quote(s)}")
    return seeds


def _dotted(flat: dict, where: _Where) -> dict:
    """{"apf.lam": 0.3} -> {"apf": {"lam": 0.3}} (checked against the schema by merge_over)."""
    out: dict = {}
    for key, value in flat.items():
        if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
            raise (where / str(key)).error("expected a dotted configuration key such as apf.lam")
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise (where / key).error("overlaps another key of the same mapping")
        node[parts[-1]] = value
    return out


def _world(x, where: _Where, base_dir: Path) -> tuple[str, str, str]:
    """(name, world path, mission path), both files existing."""
    if isinstance(x, str) and x and not x.endswith((".yaml", ".yml")) and "/" not in x:
        name, world, mission = x, CONFIGS / "worlds" / f"{x}.yaml", CONFIGS / "missions" / f"{x}.yaml"
    elif isinstance(x, str) and x:
        world = (base_dir / x).resolve()
        name, mission = world.stem, world.parent.parent / "missions" / world.name
        if not mission.is_file():
            mission = CONFIGS / "missions" / world.name
    elif isinstance(x, dict):
        _mapping(x, where, WORLD_KEYS)
        for k in ("world", "mission"):
            if not isinstance(x.get(k), str) or not x[k]:
                raise (where / k).error(f"expected a file path, got {quote(x.get(k))}")
        world, mission = (base_dir / x["world"]).resolve(), (base_dir / x["mission"]).resolve()
        name = _name(x.get("name", world.stem), where / "name")
    else:
        raise where.error(f"expected a world name, a world file or {{world: FILE, mission: FILE}}, got {quote(x)}")
    for what, p in (("world", world), ("mission", mission)):
        if not Path(p).is_file():
            raise where.error(f"no {what} file {p}" + (f" (worlds: {_known_worlds()})" if what == "world" else ""))
    return name, str(Path(world).resolve()), str(Path(mission).resolve())


def _known_worlds() -> str:
    return ", ".join(sorted(p.stem for p in (CONFIGS / "worlds").glob("*.yaml")))


def _method(x, where: _Where) -> tuple[str, str, dict]:
    """(name, mode, dotted overrides)."""
    if isinstance(x, str):
        if x not in MODES:
            raise where.error(f"expected one of {', '.join(MODES)} or {{name: N, mode: M, set: {{...}}}}, got {quote(x)}")
        return x, x, {}
    m = _mapping(x, where, METHOD_KEYS)
    if "name" not in m:
        raise (where / "name").error("missing (a method with settings needs a name)")
    name = _name(m["name"], where / "name")
    mode = m.get("mode", "active")
    if mode not in MODES:
        raise (where / "mode").error(f"expected one of {', '.join(MODES)}, got {quote(mode)}")
    sets = m.get("set", {})
    if not isinstance(sets, dict):
        raise (where / "set").error(f"expected a mapping of configuration keys to values, got {_kind(sets)}")
    return name, mode, sets


def _apply(cfg: dict, overrides: dict, where: _Where) -> dict:
    """`overrides` (dotted keys) merged into `cfg` with the configuration's checks; a refusal
    names the spec's key, then the configuration's."""
    try:
        return merge_over(cfg, _dotted(overrides, where), where.path, "")
    except ConfigError as exc:
        text, head = str(exc), f"{where.path}: "
        raise where.error(text[len(head):] if text.startswith(head) else text) from None


def load_spec(path: str | Path, base_cfg: dict, first_seed: int | None = None,
              seeds_for: Callable[[int], int] | None = None) -> Spec:
    """Read and check the spec at `path` against `base_cfg` (defaults + --config); every run it
    describes, in order (experiments, worlds, methods, states, parameter values, seeds).
    `first_seed` replaces the spec's `first_seed` (where seeds are a count); `seeds_for` maps a
    count of seeds to the count to run (a study's --study-trials)."""
    path = Path(path)
    data = load_yaml_file(path, "sweep spec")
    top = _Where(path)
    if data is None:
        raise top.error("empty spec (expected worlds, methods, parameters, seeds)")
    _mapping(data, top, TOP_KEYS)
    name = data.get("name", path.stem)
    name = _name(name, top / "name")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise (top / "description").error(f"expected a string, got {_kind(desc)}")
    shared = {k: data[k] for k in SHARED_KEYS if k in data}
    if "experiments" in data:
        exps = data["experiments"]
        if not isinstance(exps, list) or not exps:
            raise (top / "experiments").error("expected a non-empty list of experiments")
        groups = [(top / "experiments" / i, e) for i, e in enumerate(exps)]
    else:
        groups = [(top, {"name": name})]
    runs: list[Run] = []
    names: list[str] = []
    params_seen: list[str] = []
    top_cfg = data.get("config")
    for where, exp in groups:
        _mapping(exp, where, EXPERIMENT_KEYS if where is not top else TOP_KEYS)
        if "name" not in exp:
            raise (where / "name").error("missing (every experiment needs a name)")
        ename = _name(exp["name"], where / "name")
        if ename in names:
            raise (where / "name").error(f"{ename!r} names two experiments")
        names.append(ename)
        label = exp.get("label", ename)
        if not isinstance(label, str):
            raise (where / "label").error(f"expected a string, got {_kind(label)}")
        get = lambda k, d=None: exp.get(k, shared.get(k, d))      # noqa: E731
        src = lambda k: where if k in exp else top                 # noqa: E731
        cfg0 = copy.deepcopy(base_cfg)
        if top_cfg is not None:
            merge_over(cfg0, top_cfg, path, "config")
        if "config" in exp and where is not top:
            merge_over(cfg0, exp["config"], path, (where / "config").key)
        if "worlds" not in exp and "worlds" not in shared:
            raise (where / "worlds").error("missing (expected a list of worlds)")
        worlds = [_world(w, src("worlds") / "worlds" / i, path.parent)
                  for i, w in enumerate(_axis(get("worlds"), src("worlds") / "worlds"))]
        mw = src("methods") / "methods"
        methods = [(mw / i, *_method(m, mw / i)) for i, m in enumerate(_axis(get("methods", ["active"]), mw))]
        if len({m[1] for m in methods}) < len(methods):
            raise (src("methods") / "methods").error("two methods have the same name")
        states = _axis(get("state", "mocap"), src("state") / "state")
        for i, s in enumerate(states):
            if s not in STATES:
                raise (src("state") / "state" / i if isinstance(get("state"), list) else src("state") / "state").error(
                    f"expected mocap or vo, got {quote(s)}")
        pw = src("parameters") / "parameters"
        pmap = get("parameters", {})
        if not isinstance(pmap, dict):
            raise pw.error(f"expected a mapping of configuration keys to lists of values, got {_kind(pmap)}")
        axes = [(k, _axis(v, pw / str(k))) for k, v in pmap.items()]
        for k, _ in axes:
            if k not in params_seen:
                params_seen.append(k)
        fs = get("first_seed")
        if first_seed is not None:
            fs = first_seed
        if fs is not None and (isinstance(fs, bool) or not isinstance(fs, int) or not 0 <= fs <= SEED_MAX):
            raise (src("first_seed") / "first_seed").error(f"expected a seed in [0, {SEED_MAX}], got {quote(fs)}")
        if "seeds" not in exp and "seeds" not in shared:
            raise (where / "seeds").error("missing (a number of seeds or a list of seeds)")
        count = get("seeds")
        if seeds_for is not None and isinstance(count, int) and not isinstance(count, bool) and count >= 1:
            count = seeds_for(count)
        seeds = _seeds(count, fs, src("seeds") / "seeds")
        for (wname, wpath, mpath), (mwhere, mname, mode, sets), state in itertools.product(worlds, methods, states):
            cfg_m = apply_mode(copy.deepcopy(cfg0), passive=mode == "passive", autotune=mode == "autotune")
            if sets:
                _apply(cfg_m, sets, mwhere / "set")
            for values in itertools.product(*(v for _, v in axes)):
                cfg = copy.deepcopy(cfg_m)
                for (k, vals), v in zip(axes, values):
                    _apply(cfg, {k: v}, pw / k / _index(vals, v))
                params = tuple((k, v) for (k, _), v in zip(axes, values))
                parts = [ename]
                parts += [wname] if len(worlds) > 1 else []
                parts += [mname] if len(methods) > 1 else []
                parts += [state] if len(states) > 1 else []
                parts += [f"{k}={_value_text(v)}" for k, v in params]
                for seed in seeds:
                    runs.append(Run(_slug("__".join(parts + [f"s{seed:04d}"])), ename, label, wname, wpath, mpath,
                                    mname, state, params, seed, cfg))
    ids = [r.id for r in runs]
    if len(set(ids)) < len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise top.error(f"two runs would share the result folder {dup!r} (names or values differ only in "
                        f"characters a folder name cannot hold)")
    return Spec(path, name, desc, runs, names, params_seen)


def _index(values: list, v) -> int:
    return next(i for i, x in enumerate(values) if x is v)


def _value_text(v) -> str:
    return json.dumps(v) if isinstance(v, (list, dict, bool)) or v is None else str(v)


def _slug(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.=+-]+", "-", text)
    if len(s) > 150:                          # long value lists: keep the start, hash the rest
        s = s[:130] + "-" + hashlib.sha256(text.encode()).hexdigest()[:12]
    return s


def lookup(cfg: dict, dotted: str):
    """The value at a dotted key of a configuration (None if absent)."""
    node = cfg
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node

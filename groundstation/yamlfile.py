"""The one bounded YAML reader, and the one-line error of any input file.

Every YAML file the program reads (configuration, missions, worlds, camera_info, sweep specs)
goes through `load_yaml_file`: libyaml's parser, PyYAML's safe constructor, and fixed bounds
checked while the document is composed, before any Python object is built. `quote` keeps an
error message one short line whatever a file holds. (Split from groundstation/config.py, which
re-exports these names.)
"""
from __future__ import annotations

import re
import reprlib
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """One clear line: file, key, what was expected."""


# ---- the one bounded YAML reader ----------------------------------------------------------
# Every YAML file the program reads (configuration, missions, worlds, camera_info) goes through
# `load_yaml_file`. The bounds are fixed (not configuration keys: the configuration itself is
# read through them) and far above any real file (configs/default.yaml is ~16 kB and ~400 values).
MAX_YAML_BYTES = 1 << 20          # ours: 1 MiB, 60x the default configuration
MAX_YAML_DEPTH = 100              # ours: nesting levels (real files use <= 5)
MAX_YAML_NODES = 100_000          # ours: values with aliases expanded (PyYAML builds ~10 us a value)
MAX_YAML_CHARS = 4 * MAX_YAML_BYTES   # ours: scalar characters with aliases expanded
_ALLOWED_TAGS = {"!"} | {f"tag:yaml.org,2002:{t}" for t in ("null", "bool", "int", "float", "str", "seq", "map")}
_YAML_PREFIX = "tag:yaml.org,2002:"


class _Refused(Exception):
    """Raised inside the composer: a bound was exceeded at `mark`."""

    def __init__(self, message: str, mark=None):
        super().__init__(message)
        self.mark = mark


class _BoundedComposer(yaml.composer.Composer):
    """PyYAML's composer with a depth bound, a tag whitelist and the expanded size counted as
    the document is composed, so an alias bomb or a 5000-level nesting is refused before any
    Python object is built (construction, not parsing, is the slow and recursive part)."""

    def __init__(self):
        super().__init__()
        self._depth = 0
        self._nodes = self._chars = 0                 # composed so far, aliases expanded
        self._sizes: dict[str, tuple[int, int]] = {}  # anchor -> expanded (nodes, chars)

    def _grow(self, nodes: int, chars: int, mark) -> None:
        self._nodes += nodes
        self._chars += chars
        if self._nodes > MAX_YAML_NODES:
            raise _Refused(f"more than {MAX_YAML_NODES} values (aliases counted expanded)", mark)
        if self._chars > MAX_YAML_CHARS:
            raise _Refused(f"more than {MAX_YAML_CHARS} characters of text (aliases counted expanded)", mark)

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            size = self._sizes.get(event.anchor)
            if size is None and event.anchor in self.anchors:
                raise _Refused(f"alias *{quote(event.anchor, 20, repr_=False)} refers to a value that "
                               f"contains it", event.start_mark)
            if size is not None:
                self._grow(*size, event.start_mark)
            return super().compose_node(parent, index)     # an undefined alias: PyYAML's error
        tag = event.tag
        if tag is not None and tag not in _ALLOWED_TAGS:
            shown = "!!" + tag[len(_YAML_PREFIX):] if tag.startswith(_YAML_PREFIX) else tag
            raise _Refused(f"tag {quote(shown, 40, repr_=False)} is not allowed (plain YAML values only)",
                           event.start_mark)
        if self._depth >= MAX_YAML_DEPTH:
            raise _Refused(f"nested deeper than {MAX_YAML_DEPTH} levels", event.start_mark)
        start = (self._nodes, self._chars)
        self._depth += 1
        node = super().compose_node(parent, index)
        self._depth -= 1
        self._grow(1, len(node.value) if isinstance(node, yaml.ScalarNode) else 0, event.start_mark)
        if event.anchor is not None:                 # what each later alias of it will add
            self._sizes[event.anchor] = (self._nodes - start[0], self._chars - start[1])
        return node

    def compose_document(self):
        self._sizes = {}
        return super().compose_document()


class _Yaml12Resolver(yaml.resolver.Resolver):
    """YAML 1.1 resolution plus YAML 1.2's float forms without a dot or an exponent sign
    (`1e-9`, `1.0e308`, `.5e3`), which YAML 1.1 reads as strings."""


_Yaml12Resolver.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))

try:                                   # libyaml's C parser: ~10x faster than the Python one
    from yaml._yaml import CParser as _Parser

    class _Loader(_BoundedComposer, _Parser, yaml.constructor.SafeConstructor, _Yaml12Resolver):
        def __init__(self, stream):
            _Parser.__init__(self, stream)
            yaml.constructor.SafeConstructor.__init__(self)
            _Yaml12Resolver.__init__(self)
            _BoundedComposer.__init__(self)
except ImportError:                    # pragma: no cover - PyYAML built without libyaml
    class _Loader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser, _BoundedComposer,
                  yaml.constructor.SafeConstructor, _Yaml12Resolver):
        def __init__(self, stream):
            yaml.reader.Reader.__init__(self, stream)
            yaml.scanner.Scanner.__init__(self)
            yaml.parser.Parser.__init__(self)
            _BoundedComposer.__init__(self)
            yaml.constructor.SafeConstructor.__init__(self)
            _Yaml12Resolver.__init__(self)


def _at(mark) -> str:
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""


def load_yaml_file(path: str | Path, what: str = "YAML file") -> Any:
    """Read one YAML document from `path` within fixed bounds (size, nesting depth, expanded
    size, plain tags only) with the safe constructor. Any failure is a one-line ConfigError
    naming the file; `what` ("configuration file", "world file", ...) says which kind of file it is."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_YAML_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory (expected a {what})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.__class__.__name__}: {quote(str(exc.strerror or exc), 80, repr_=False)})") from None
    if len(raw) > MAX_YAML_BYTES:
        try:
            size = f"{path.stat().st_size / 1e6:.1f} MB"
        except OSError:
            size = "more than that"
        raise ConfigError(f"{path}: too large for a {what} ({size}; at most {MAX_YAML_BYTES // 1024} KiB)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    loader = _Loader(text)
    try:
        return loader.get_single_data()
    except _Refused as exc:
        raise ConfigError(f"{path}: refused{_at(exc.mark)}: {exc}") from None
    except yaml.YAMLError as exc:
        problem = "; ".join(str(x) for x in (getattr(exc, "context", None), getattr(exc, "problem", None)) if x) \
            or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML{_at(getattr(exc, 'problem_mark', None))}: "
                          f"{quote(problem, 100, repr_=False)}") from None
    except (ValueError, TypeError, OverflowError) as exc:   # e.g. a date 2001-13-45, an int of 5000 digits
        raise ConfigError(f"{path}: not valid YAML: a value cannot be read "
                          f"({quote(str(exc), 80, repr_=False)})") from None
    finally:
        loader.dispose()


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxstring, _REPR.maxother = 3, 4, 4, 40, 40


def quote(value: Any, limit: int = 60, repr_: bool = True) -> str:
    """`repr(value)` (or `str`) cut to `limit` characters, without ever building the whole text:
    an error message must stay one short line whatever a file holds (an alias bomb's full repr
    is gigabytes)."""
    if repr_:
        text = _REPR.repr(value)
    elif isinstance(value, str):
        text = value[: limit + 1]
    else:
        text = _REPR.repr(value)
    text = " ".join(text.split())        # one line
    return text if len(text) <= limit else text[: limit - 3] + "..."

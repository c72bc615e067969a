"""The `groundstation` command: the composition root.

This package is the one place that knows every concrete part: each module here is one
subcommand that builds drivers and ui objects from URIs and configuration and hands them to the
pure core. A subcommand module defines `NAME`, `HELP`, `add_arguments(parser)` and
`run(args) -> int`; modules are discovered, so adding a subcommand touches no other file.
Modules with a leading underscore are shared by subcommands and never discovered: `_runs`
(simulated runs, trials, outputs), `_modes` (--passive / --lambda / --autotune), `_outputs`
(output paths checked before work), `_signals` (SIGTERM / SIGHUP as Ctrl-C), `_study`,
`_sweep` and `_sweep_spec` (groundstation sweep), `_executors` (where runs execute).

What reaches the user's terminal (the traceback policy):
- a mistake the user can fix (bad option, configuration, missing file, bad URI: `UsageError`,
  `ConfigError`, or what argparse refuses) is one line on stderr, exit status 2;
- anything else that escapes a command is an internal error: one line naming the exception
  and a hint to run again with `--debug`, exit status 1; the same for an exception that ends
  a thread (threading.excepthook);
- log records (ours, and cflib's, which puts whole tracebacks into its messages when a
  connection fails) are put on one line with the traceback left out;
- `groundstation --debug COMMAND ...` (or `COMMAND --debug`) shows every traceback and whole
  log messages instead.
Ctrl-C that a command does not handle itself is exit status 130.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
import threading

from groundstation.config import ConfigError

DEBUG_HINT = "run again with --debug for the traceback"


class UsageError(Exception):
    """A mistake in what the user asked for: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, but a refused argument is one line (argparse prints the usage block first)."""

    def error(self, message: str):
        message = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")

    def _get_values(self, action, arg_strings):
        # Python 3.11's argparse turns `--opt=--` into an empty list instead of refusing it
        if action.nargs is None and action.option_strings and list(arg_strings) == ["--"]:
            self.error(f"argument {'/'.join(action.option_strings)}: expected a value, got '--'")
        return super()._get_values(action, arg_strings)


def _commands():
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        yield importlib.import_module(f"{__name__}.{info.name}")


DEBUG_HELP = "show Python tracebacks and whole log messages (internal errors, cflib's own)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="groundstation",
        description="Crazyflie ground station with low-level active visual navigation.")
    parser.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in _commands():
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        # SUPPRESS: a subcommand's default never overrides `groundstation --debug COMMAND`
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
        p.set_defaults(_run=module.run)
    return parser


# ---- what reaches the terminal --------------------------------------------------------------
def one_line(text: str, limit: int = 300) -> str:
    """The first non-empty line of `text`, at most `limit` characters."""
    for line in str(text).splitlines():
        if line.strip():
            line = line.strip()
            return line if len(line) <= limit else line[:limit - 3] + "..."
    return ""


def without_traceback(text: str, limit: int = 300) -> str:
    """`text` on one line with any embedded traceback left out (cflib formats whole tracebacks
    into its log messages): the lines around it are kept, joined by spaces."""
    kept, in_traceback = [], False
    for line in str(text).splitlines():
        if line.startswith("Traceback (most recent call last)"):
            in_traceback = True
            continue
        if in_traceback:
            if line[:1].isspace() or not line.strip():
                continue                        # frames and source lines
            in_traceback = False                # the exception line closes it (cflib says it already)
            continue
        if line.strip():
            kept.append(line.strip())
    return one_line(" ".join(kept), limit)


class _FirstLine(logging.Filter):
    """Puts each record on one line, tracebacks left out (without_traceback); no exc_info."""

    def __init__(self):
        super().__init__()
        self.debug = False

    def filter(self, record: logging.LogRecord) -> bool:
        if self.debug:
            return True
        msg = without_traceback(record.getMessage()) or record.levelname.lower()
        if record.name.split(".")[0] == "cflib":
            msg = f"cflib: {msg}"
        record.msg, record.args = msg, None
        record.exc_info = record.exc_text = record.stack_info = None
        return True


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever sys.stderr is at the time (tests swap it)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


_log_filter = _FirstLine()


def configure_output(debug: bool) -> None:
    """Logging and uncaught thread exceptions as the module docstring says (idempotent)."""
    _log_filter.debug = debug
    root = logging.getLogger()
    if not any(isinstance(h, _StderrHandler) for h in root.handlers):
        handler = _StderrHandler()
        handler.setLevel(logging.WARNING)           # what Python's last-resort handler shows
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler.addFilter(_log_filter)
        root.addHandler(handler)


def _thread_hook(debug: bool, previous):
    def hook(a) -> None:
        if debug or a.exc_type is SystemExit:
            return previous(a)
        name = a.thread.name if a.thread is not None else "?"
        print(f"groundstation: internal error in thread {name}: {a.exc_type.__name__}: "
              f"{one_line(a.exc_value)} ({DEBUG_HINT})", file=sys.stderr)
    return hook


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    debug = bool(getattr(args, "debug", False))
    configure_output(debug)
    previous_hook = threading.excepthook
    threading.excepthook = _thread_hook(debug, previous_hook)
    try:
        return int(args._run(args) or 0)
    except (ConfigError, UsageError) as exc:
        print(f"groundstation {args.command}: {one_line(exc, 1000)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"groundstation {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:                        # an internal error: one line, unless --debug
        if debug:
            raise
        print(f"groundstation {args.command}: internal error: {type(exc).__name__}: {one_line(exc)} "
              f"({DEBUG_HINT})", file=sys.stderr)
        return 1
    finally:
        threading.excepthook = previous_hook


if __name__ == "__main__":
    sys.exit(main())

"""The method's modes on the command line: --passive | --lambda X | --autotune, and --paper.

Shared by `groundstation sim` (and its study) and `groundstation fly`, which fly the same
modes: `add_mode_arguments` declares them, `apply_mode` writes the choice into a configuration
(the loop reads lambda and auto-tuning from there), `mode_name` labels it for reports.
`apply_paper` is the paper's configuration (`--paper`, declared by `add_paper_argument`): the
paper's global selection of the 100 strongest corners, no planner, the paper's λ and θ̂_cs
(simulation 0.4 / 60 deg, flights 0.45 / 30 deg); it goes first, so --passive / --lambda /
--autotune still apply on top of it.
"""
from __future__ import annotations

import math

from groundstation.cli import UsageError


def add_mode_arguments(p) -> None:
    """--passive | --lambda X | --autotune, mutually exclusive."""
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--passive", action="store_true",
                      help="fly the goal velocity alone (lambda = 1, no planner: the straight line)")
    mode.add_argument("--lambda", dest="lam", type=float, metavar="X", help="fixed goal weight lambda in [0, 1]")
    mode.add_argument("--autotune", action="store_true", help="auto-tune lambda from the number of features")


def apply_mode(cfg: dict, passive: bool = False, lam: float | None = None, autotune: bool = False) -> dict:
    """--passive: lambda = 1 and no planner (the paper's passive flight: the goal velocity alone,
    straight to the waypoint); --lambda X; --autotune. Changes and returns `cfg`."""
    if passive:
        cfg["apf"]["lam"] = 1.0
        cfg["autotune"]["enabled"] = False
        cfg["navigation"]["planner"] = "off"
    elif lam is not None:
        if not 0.0 <= lam <= 1.0 or not math.isfinite(lam):
            raise UsageError(f"--lambda: expected a value in [0, 1], got {lam}")
        cfg["apf"]["lam"] = float(lam)
        cfg["autotune"]["enabled"] = False
    elif autotune:
        cfg["autotune"]["enabled"] = True
    return cfg


# The paper's values (Sec. V): simulation and flights.
PAPER = {"sim": {"lam": 0.4, "theta_cs_hat_deg": 60.0}, "flight": {"lam": 0.45, "theta_cs_hat_deg": 30.0}}


def add_paper_argument(p) -> None:
    p.add_argument("--paper", action="store_true",
                   help="the paper's configuration: global corner selection, no planner, the paper's lambda and theta_cs")


def apply_paper(cfg: dict, setting: str = "sim") -> dict:
    """The paper's configuration (`setting` sim or flight) written into `cfg`; changes and returns it."""
    if setting not in PAPER:
        raise ValueError(f"setting: expected sim or flight, got {setting!r}")
    cfg["frontend"]["selection"] = "global"
    cfg["navigation"]["planner"] = "off"
    cfg["apf"]["lam"] = PAPER[setting]["lam"]
    cfg["apf"]["theta_cs_hat_deg"] = PAPER[setting]["theta_cs_hat_deg"]
    cfg["autotune"]["enabled"] = False
    return cfg


def mode_name(args) -> str:
    """A label for the mode the arguments chose."""
    if args.passive:
        base = "passive (lambda 1)"
    elif args.lam is not None:
        base = f"active lambda {args.lam:g}"
    elif args.autotune:
        base = "active auto-tuned lambda"
    else:
        base = None
    if getattr(args, "paper", False):
        return "the paper's configuration" + (f", {base}" if base else "")
    return base or "active (configured lambda)"

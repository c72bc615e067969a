"""The paper study as a sweep spec (configs/sweeps/paper.yaml): the cells, trials, states and
configurations `sim --study paper` flies, as the study defines them (cli/_study.py)."""
from groundstation.cli._study import SPEC, cell_config, load, plan
from groundstation.config import load_config

E1 = ("e1_plain_strip_passive", "e1_plain_strip_active")
FEW = ("e1b_gap_passive", "e1b_gap_active", "e1b_corridor_passive", "e1b_corridor_active", "e2_textured_active",
       "e5_plain_strip_global", "e5_textured_global")
THREE = ("e2_textured_passive", "e3_lambda_0.3", "e3_lambda_0.4", "e3_lambda_0.5", "e3_lambda_0.6",
         "e3_lambda_auto", "e4_bifurcation", "e4_dead_end")
E6 = tuple(f"e6_{w}_planner" for w in ("plain_strip", "gap", "corridor", "textured", "bifurcation", "dead_end"))


def test_the_paper_spec_holds_the_studys_cells_with_their_trials():
    cells = {c.key: c for c in plan(15)}
    assert set(cells) == set(E1 + FEW + THREE + E6) and sum(c.trials for c in cells.values()) == 107
    assert all(cells[k].trials == 15 for k in E1) and all(cells[k].trials == 5 for k in FEW)
    assert all(cells[k].trials == 3 for k in THREE + E6)
    # --study-trials N: N for the E1 cells, max(3, N // 3) for the few, the 3-trial cells stay
    for n, few in ((1, 3), (30, 10)):
        scaled = {c.key: c.trials for c in plan(n)}
        assert [scaled[k] for k in E1] == [n, n] and {scaled[k] for k in FEW} == {few}
        assert {scaled[k] for k in THREE + E6} == {3}
    assert [r.seed for r in cells["e1_plain_strip_active"].runs] == list(range(15))
    assert [r.seed for r in load(3, first_seed=100)[1][0].runs] == [100, 101, 102]


def test_each_cell_flies_the_worlds_states_and_configuration_of_the_study():
    base = load_config()
    cells = {c.key: c for c in plan(3, base)}
    cfg = {k: cell_config(base, c) for k, c in cells.items()}
    assert {(c.world, c.state) for k, c in cells.items() if k.startswith("e1_")} == {("paper_plain_strip", "vo")}
    assert cells["e4_dead_end"].world == "paper_dead_end" and cells["e4_dead_end"].state == "mocap"
    for k in ("e1_plain_strip_passive", "e1b_gap_passive", "e1b_corridor_passive", "e2_textured_passive"):
        assert cfg[k]["apf"]["lam"] == 1.0 and not cfg[k]["autotune"]["enabled"], k
    for lam in (0.3, 0.4, 0.5, 0.6):
        c = cfg[f"e3_lambda_{lam}"]
        assert c["apf"]["lam"] == lam and not c["autotune"]["enabled"]
        assert cells[f"e3_lambda_{lam}"].label == f"lambda {lam}"
    assert cfg["e3_lambda_auto"]["autotune"]["enabled"]
    assert cfg["e5_textured_global"]["frontend"]["selection"] == "global"
    # E1-E5 fly the paper's method: the defaults with the planner off; E6 the defaults (planner on)
    paper = {**base, "navigation": {**base["navigation"], "planner": "off"}}
    assert cfg["e1_plain_strip_active"] == paper and cfg["e2_textured_active"] == paper
    assert all(cfg[k]["navigation"]["planner"] == "off" for k in E1 + FEW + THREE)
    assert all(cfg[k] == base for k in E6) and base["navigation"]["planner"] == "texture"
    assert SPEC.name == "paper.yaml"

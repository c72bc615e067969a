"""`groundstation sweep`: a spec's product of runs, identical per seed on every executor (this
process, two local processes, a Dask LocalCluster), resumable, checked before anything runs,
with results.csv, the summary table and the plots a user reads. Tiny runs: the 5 m world,
1.5 s of simulated flight."""
import csv
import io
import json
import logging

import pytest

from groundstation.cli import main
from groundstation.cli._sweep import Progress
from groundstation.config import DEFAULTS_PATH

WORLD = str(DEFAULTS_PATH.parent / "worlds" / "test_gap_detour.yaml")
SPEC = """\
name: tiny
seeds: 2
config: {sim: {timeout_s: 1.5}}
worlds: [test_gap_detour]
methods: [passive, {name: wide, set: {apf.theta_cs_hat_deg: 120.0}}]
parameters:
  apf.lam: [0.3, 0.6]
"""
N_RUNS = 8


def spec_file(tmp_path, text=SPEC, name="spec.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def rows(out):
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def comparable(out):
    """results.csv without the wall-clock column, and every run's trajectory."""
    res = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows(out)]
    traj = {d.name: (d / "trajectory.csv").read_text() for d in sorted((out / "runs").iterdir())}
    return res, traj


@pytest.fixture(scope="module")
def local_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("sweep")
    spec = spec_file(base)
    one, two = base / "one", base / "two"
    assert main(["sweep", spec, "--out", str(one)]) == 0
    assert main(["sweep", spec, "--out", str(two), "--jobs", "2"]) == 0
    return spec, one, two


def test_a_sweep_writes_one_row_per_run_a_table_and_plots(local_runs, capsys):
    _, one, _ = local_runs
    res = rows(one)
    assert len(res) == N_RUNS and len({r["run"] for r in res}) == N_RUNS
    assert {(r["method"], r["apf.lam"], r["seed"]) for r in res} == {
        (m, lam, s) for m in ("passive", "wide") for lam in ("0.3", "0.6") for s in ("0", "1")}
    # the parameter applies on top of the method; the method's own setting is in its runs' config
    assert all(float(r["sim_time_s"]) == pytest.approx(1.5, abs=0.01) and int(r["frames"]) > 20 for r in res)
    table = (one / "summary.md").read_text()
    assert table.count("| tiny | test_gap_detour |") == 4 and "Tracked frames" in table
    assert (one / "plots" / "apf.lam.png").stat().st_size > 5_000
    for d in (one / "runs").iterdir():
        s = json.loads((d / "summary.json").read_text())
        assert s["run"]["id"] == d.name and s["fingerprint"] and "tracked_fraction" in s["summary"]


def test_results_are_identical_in_one_process_two_processes_and_on_a_dask_cluster(local_runs, tmp_path):
    from distributed import LocalCluster

    spec, one, two = local_runs
    assert comparable(one) == comparable(two)
    dask_out = tmp_path / "dask"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster:
        assert main(["sweep", spec, "--out", str(dask_out), "--cluster", cluster.scheduler_address]) == 0
        # `sim --trials` takes the cluster too: the same trials as in this process
        sim_out, here = tmp_path / "sim_dask", tmp_path / "sim_here"
        args = ["sim", "--world", WORLD, "--mission", spec_file(tmp_path, MISSION, "m.yaml"), "--trials", "2"]
        assert main(args + ["--out", str(sim_out), "--cluster", cluster.scheduler_address]) == 0
    assert main(args + ["--out", str(here)]) == 0
    assert comparable(one) == comparable(dask_out)
    assert (sim_out / "trajectory.csv").read_text() == (here / "trajectory.csv").read_text()


MISSION = ("name: short\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\n"
           "waypoints: [[6.5, 1.8]]\ntimeout_s: 1.5\n")


def test_a_resumed_sweep_runs_only_what_is_missing(local_runs, tmp_path, capsys):
    import shutil

    spec, one, _ = local_runs
    out = tmp_path / "resume"
    shutil.copytree(one, out)
    runs = sorted((out / "runs").iterdir())
    (runs[0] / "summary.json").unlink()                    # killed before its summary: not on disk
    shutil.rmtree(runs[1])                                 # never run
    kept = {d.name: (d / "summary.json").stat().st_mtime_ns for d in runs[2:]}
    capsys.readouterr()
    assert main(["sweep", spec, "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "ran 2 " in said and f"{N_RUNS - 2} on disk already" in said
    assert {d.name: (d / "summary.json").stat().st_mtime_ns for d in runs[2:]} == kept
    assert comparable(out) == comparable(one)
    # the same folder with a changed configuration: every run is done again
    changed = spec_file(tmp_path, SPEC.replace("timeout_s: 1.5", "timeout_s: 1.0"), "changed.yaml")
    assert main(["sweep", changed, "--out", str(out), "--dry-run"]) == 0
    assert f"{N_RUNS} runs, 0 on disk, {N_RUNS} to run" in capsys.readouterr().out


def test_a_failing_run_is_one_line_the_others_are_kept_and_the_next_start_retries_it(tmp_path, capsys, monkeypatch):
    import groundstation.cli._sweep as sweep_mod

    real = sweep_mod.run_here

    def flaky(sc, seed):
        if seed == 1 and sc.cfg["apf"]["lam"] == 0.6:
            raise RuntimeError("simulated failure")
        return real(sc, seed)

    spec = spec_file(tmp_path, SPEC.replace("methods: [passive, {name: wide, set: {apf.theta_cs_hat_deg: 120.0}}]",
                                            "methods: [passive]"))
    out = tmp_path / "out"
    monkeypatch.setattr(sweep_mod, "run_here", flaky)
    assert main(["sweep", spec, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "run tiny__apf.lam=0.6__s0001 failed: RuntimeError: simulated failure" in err
    assert "1 of 4 runs failed" in err and "Traceback" not in err
    assert len(rows(out)) == 3
    monkeypatch.setattr(sweep_mod, "run_here", real)
    assert main(["sweep", spec, "--out", str(out)]) == 0
    assert "ran 1 " in capsys.readouterr().out and len(rows(out)) == 4


@pytest.mark.parametrize("text, says", [
    (SPEC + "colour: blue\n", "colour: unknown key"),
    (SPEC.replace("apf.lam: [0.3, 0.6]", "apf.lam: []"), "parameters.apf.lam: empty axis"),
    (SPEC.replace("worlds: [test_gap_detour]", "worlds: [atlantis]"), "worlds[0]: no world file"),
    (SPEC.replace("worlds: [test_gap_detour]", "worlds: []"), "worlds: empty axis"),
    (SPEC.replace("seeds: 2", "seeds: 0"), "seeds: expected a number of seeds in [1, 10000], got 0"),
    (SPEC.replace("apf.lam: [0.3, 0.6]", "apf.lam: [0.3, 1.5]"),
     "parameters.apf.lam[1]: apf.lam: expected a value in [0.0, 1.0], got 1.5"),
    (SPEC.replace("apf.lam: [0.3, 0.6]", "apf.lambda: [0.3]"), "apf.lambda: unknown key"),
    (SPEC.replace("methods: [passive,", "methods: [hover,"), "methods[0]: expected one of passive, active, autotune"),
    (SPEC.replace("apf.lam: [0.3, 0.6]", "apf.lam: [0.3, 0.3]"), "parameters.apf.lam[1]: 0.3 appears twice"),
    ("experiments: [{name: a, seeds: 1, worlds: [test_gap_detour], stat: vo}]\n", "experiments[0].stat: unknown key"),
    ("[1, 2]\n", "top level: expected a mapping"),
])
def test_a_bad_spec_is_one_line_and_exit_2_before_anything_runs(tmp_path, capsys, text, says):
    out = tmp_path / "out"
    assert main(["sweep", spec_file(tmp_path, text), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err and "spec.yaml" in err, err
    assert not out.exists()


def test_bad_options_are_refused_before_the_spec_is_read(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o"), "--jobs", "0"]) == 2
    assert "--jobs: expected an integer in [1, 256], got 0" in capsys.readouterr().err
    assert main(["sweep", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o"), "--cluster", "localhost"]) == 2
    assert "--cluster: expected a scheduler address" in capsys.readouterr().err
    assert main(["sweep", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "none.yaml: file not found" in capsys.readouterr().err


def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    import groundstation.cli._executors as ex

    monkeypatch.setattr(ex, "CONNECT_TIMEOUT_S", 1.0)
    rc = main(["sweep", spec_file(tmp_path), "--out", str(tmp_path / "o"), "--cluster", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "cannot reach a Dask scheduler at tcp://127.0.0.1:9" in err


class FakeTTY(io.StringIO):
    def isatty(self):
        return True


def test_the_progress_line_has_an_eta_on_a_terminal_and_is_silent_otherwise():
    now = [0.0]
    tty = FakeTTY()
    bar = Progress(10, 4, tty, clock=lambda: now[0])
    now[0] = 30.0
    bar.step()
    bar.step()                                       # 2 runs in 30 s: 15 s each, 4 left
    assert bar.line().startswith("sweep: 6/10 runs (4 on disk)") and "elapsed 0:30" in bar.line()
    assert bar.line().endswith("ETA 1:00") and "\r" in tty.getvalue()
    quiet = io.StringIO()
    bar = Progress(3, 0, quiet)
    bar.step()
    bar.close()
    assert quiet.getvalue() == ""

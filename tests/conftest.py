"""Shared fixtures, and the gate of the hardware suite: tests/hardware/ is collected only with
`--hardware` (`make test-hardware`), so `make test` never flies, whatever the environment names."""
import os
from pathlib import Path

import pytest

from drivers.sim.crazyflie import SimCrazyflie
from sim_process import ProcessSim

HARDWARE_DIR = Path(__file__).resolve().parent / "hardware"


def pytest_addoption(parser):
    parser.addoption("--hardware", action="store_true",
                     help="collect tests/hardware/: real devices named by GS_* variables (make test-hardware)")


# `make test` runs two workers (pytest-xdist, `--dist loadgroup`). These modules only compute
# (batch simulations, geometry, files): they go to one worker, which runs at the lowest CPU
# priority. Every other module runs something in real time (mock flights, links, the viewer,
# capture, replay, timing choices): they go to the other worker, one after another, so a mock
# flight never waits for the CPU behind a simulation or another flight. (With another `--dist`
# a worker runs both kinds, and once niced stays so: run the suite as `make test` does.)
BATCH_MODULES = frozenset({
    "test_apf", "test_autotune_lowpass", "test_calibration", "test_camera_info", "test_camera_model",
    "test_cli_option_properties", "test_config", "test_corners", "test_corners_reference", "test_frameclock",
    "test_hostile_files", "test_mission", "test_navigator", "test_odometry", "test_overlays", "test_planner",
    "test_planner_sim", "test_planner_study", "test_planner_viz", "test_rotations", "test_signal_gate",
    "test_sim_camera", "test_sim_pipeline", "test_sim_world", "test_simulate", "test_study_spec",
    "test_supervisor", "test_sweep", "test_texture_map", "test_timebuffer", "test_timesync", "test_vehicle",
    "test_vision", "test_world_bounds", "test_yaml_properties",
})
BATCH_NICE = 19


def pytest_configure(config):
    config.addinivalue_line("markers", "xdist_group(name): the pytest-xdist worker group (tests/conftest.py)")


def pytest_collection_modifyitems(config, items):
    for item in items:
        group = "batch" if item.path.stem in BATCH_MODULES else "realtime"
        item.add_marker(pytest.mark.xdist_group(group))


def pytest_runtest_setup(item):
    """The batch worker lowers its priority once, before its first test (its threads and child
    processes inherit it): the real-time worker then always gets the CPU it asks for."""
    if os.environ.get("PYTEST_XDIST_WORKER") and item.path.stem in BATCH_MODULES and os.getpriority(
            os.PRIO_PROCESS, 0) < BATCH_NICE:
        os.setpriority(os.PRIO_PROCESS, 0, BATCH_NICE)


def pytest_ignore_collect(collection_path, config):
    if not config.getoption("--hardware") and collection_path.resolve().is_relative_to(HARDWARE_DIR):
        return True
    return None


@pytest.fixture
def sim():
    s = SimCrazyflie(port=0, trace=True).start()
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture
def process_sim():
    """A simulated Crazyflie in a process of its own (tests/sim_process.py says why)."""
    with ProcessSim(trace=True) as s:
        yield s

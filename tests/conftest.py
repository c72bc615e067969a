"""Shared fixtures, and the gate of the hardware suite: tests/hardware/ is collected only with
`--hardware` (`make test-hardware`), so `make test` never flies, whatever the environment names."""
from pathlib import Path

import pytest

from drivers.sim.crazyflie import SimCrazyflie
from sim_process import ProcessSim

HARDWARE_DIR = Path(__file__).resolve().parent / "hardware"


def pytest_addoption(parser):
    parser.addoption("--hardware", action="store_true",
                     help="collect tests/hardware/: real devices named by GS_* variables (make test-hardware)")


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

"""The hardware suite: real devices named by environment variables, opened with the product's
own drivers (drivers/crazyflie, drivers/camera, drivers/mocap). Collected only with
`--hardware` (`make test-hardware`, see tests/conftest.py); each test is skipped, saying which
variable to set, when its device is not named.

| variable          | names                                          | e.g.                          |
|-------------------|------------------------------------------------|-------------------------------|
| `GS_CF_URI`       | the Crazyflie (through a Crazyradio)           | `radio://0/80/2M/E7E7E7E7E7`  |
| `GS_CAMERA`       | the FPV receiver                               | `/dev/video0`, `usb2.0 pc cam`|
| `GS_MOCAP`        | the motion capture                             | `optitrack://192.168.1.20`    |
| `GS_MOCAP_BODY`   | its rigid body (default `mocap.body`)          | `cf`                          |
| `GS_ALLOW_FLIGHT` | `1`: the 10 cm hop may fly (needs the two above `GS_CF_URI`, `GS_MOCAP`) | `1` |
| `GS_CONFIG`       | a configuration merged over configs/default.yaml (capture mode, link) | `my.yaml` |

The simulated devices answer too (`GS_CF_URI=udp://127.0.0.1:PORT` with `groundstation
sim-crazyflie --port PORT` running, `GS_MOCAP=sim://127.0.0.1:PORT+1000`), which proves the
suite runs; the figures it checks are those of healthy hardware.
"""
from __future__ import annotations

import os
import time

import pytest

from groundstation.config import load_config
from helpers import wait_until


def device(var: str, what: str, example: str) -> str:
    """The value of `var`, or skip the test saying which variable names which device."""
    value = os.environ.get(var, "").strip()
    if not value:
        pytest.skip(f"{var} not set: name {what} to run this test, e.g. {var}={example}")
    return value


@pytest.fixture(scope="session")
def cfg() -> dict:
    return load_config(os.environ.get("GS_CONFIG") or None)


@pytest.fixture
def cf_uri() -> str:
    return device("GS_CF_URI", "a Crazyflie", "radio://0/80/2M/E7E7E7E7E7")


@pytest.fixture
def camera_spec() -> str:
    return device("GS_CAMERA", "the FPV receiver", "/dev/video0")


@pytest.fixture
def mocap_uri() -> str:
    return device("GS_MOCAP", "a motion capture", "optitrack://192.168.1.20")


@pytest.fixture
def link(cf_uri, cfg):
    """A connected CrazyflieLink (the product's, with its configuration); closed after the test."""
    from drivers.crazyflie import CrazyflieLink, LinkConfig, user_cache_dir
    lk = CrazyflieLink.connect(cf_uri, LinkConfig.from_config(cfg), toc_cache_dir=user_cache_dir())
    try:
        yield lk
    finally:
        lk.close()


@pytest.fixture
def mocap(mocap_uri, cfg):
    """The motion capture at GS_MOCAP tracking GS_MOCAP_BODY (or `mocap.body`). A real URI goes
    through drivers.mocap; a `sim://` one, as in the composition root, through drivers.sim.mocap."""
    from dataclasses import replace

    from drivers.mocap import MocapConfig, open_mocap, parse_mocap_uri
    config = MocapConfig.from_config(cfg)
    body = os.environ.get("GS_MOCAP_BODY", "").strip()
    if body:
        config = replace(config, body=body)
    if parse_mocap_uri(mocap_uri)[0] == "sim":
        from drivers.sim.mocap import SimMocapParams, open_sim_mocap
        src = open_sim_mocap(mocap_uri, config, SimMocapParams.from_config(cfg))
    else:
        src = open_mocap(mocap_uri, config)
    try:
        yield src
    finally:
        src.close()


@pytest.fixture
def fresh_pose():
    """`fresh_pose(mocap, max_age_s)`: the newest pose once one younger than max_age_s is there."""
    def get(mocap, max_age_s: float, timeout_s: float = 5.0):
        young = max(max_age_s, 0.1)
        ok = wait_until(lambda: mocap.latest() is not None and time.monotonic() - mocap.latest().t_s <= young,
                        timeout_s, step_s=0.02)
        assert ok, f"no fresh pose of {mocap.config.body!r} from the motion capture ({mocap.health().status})"
        return mocap.latest()
    return get

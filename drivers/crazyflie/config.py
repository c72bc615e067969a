"""`LinkConfig`: the `link:` section of the configuration, checked, and the log-period
arithmetic that the check shares with the log blocks.

No I/O and nothing of cflib here. The defaults are those of configs/default.yaml (a test holds
the two together); each key's source and reason is commented there.
"""
from __future__ import annotations

from dataclasses import dataclass

from groundstation.config import ConfigError


MAX_DETECTION_S = 0.3              # a lost link is reported within this (issue 9)
PING_HZ = 10.0                     # cflib's keep-alive pings (link_statistics.py)
PING_STOP_WAIT_S = 0.2             # ours: how long stopping those pings may wait for their thread (connect.py)
MIN_PACKETS_IN_SILENCE = 4         # ours: a silence that declares the link lost spans this many packets


@dataclass(frozen=True)
class LinkConfig:
    """The `link:` section of the configuration (see configs/default.yaml for sources)."""
    connect_timeout_s: float = 8.0
    connect_retries: int = 2
    connect_retry_pause_s: float = 0.2
    toc_cache_dir: str = ""
    lost_timeout_s: float = 0.2
    monitor_period_s: float = 0.02
    reconnect_window_s: float = 2.0
    reconnect_attempt_s: float = 0.5
    ping_timeout_s: float = 0.5
    ping_loss_window: int = 50
    ping_rtt_window: int = 100
    rate_window_s: float = 1.0
    setpoint_rate_hz: float = 50.0
    command_deadline_s: float = 0.3
    hold_mode: str = "velocity"
    hold_max_age_s: float = 0.2
    takeoff_speed_mps: float = 0.3
    takeoff_tolerance_m: float = 0.1
    landing_speed_mps: float = 0.25
    fast_landing_speed_mps: float = 0.6
    landing_stop_z_m: float = 0.05
    settle_timeout_s: float = 2.0
    state_max_age_s: float = 0.5
    estimator: int = 2
    extpos_std_m: float = 0.01
    extquat_std_rad: float = 4.5e-3
    reset_timeout_s: float = 5.0
    reset_window_samples: int = 10
    reset_var_spread_m2: float = 0.001
    reset_log_period_ms: int = 100
    arming: str = "auto"
    arm_timeout_s: float = 2.0
    param_timeout_s: float = 1.0
    log_start_timeout_s: float = 2.0
    log_state_hz: float = 100.0
    log_battery_hz: float = 2.0
    log_supervisor_hz: float = 10.0
    log_radio_hz: float = 2.0
    log_budget_pps: float = 200.0
    mocap_forward: str = "extpos"
    mocap_max_age_s: float = 0.1
    max_yaw_error_deg: float = 10.0
    max_tilt_error_deg: float = 10.0
    clock_window_s: float = 5.0
    clock_jump_s: float = 1.0

    @staticmethod
    def from_config(cfg: dict) -> "LinkConfig":
        """From the whole configuration (uses `cfg['link']`, ignores its `uri` and `sim`)."""
        sec = {k: v for k, v in cfg["link"].items() if k not in ("uri", "sim")}
        lc = LinkConfig(**sec)
        lc.check()
        return lc

    def check(self) -> None:
        rates = {"log_state_hz": self.log_state_hz, "log_battery_hz": self.log_battery_hz,
                 "log_supervisor_hz": self.log_supervisor_hz, "log_radio_hz": self.log_radio_hz}
        for key, hz in rates.items():
            if hz != 0.0 and not 0.4 <= hz <= 100.0:
                raise ConfigError(f"link.{key}: expected 0 (off) or a rate in [0.4, 100] Hz "
                                  f"(log periods are 10..2540 ms), got {hz}")
        total = sum(effective_log_rate(hz) for hz in rates.values())
        if total > self.log_budget_pps:
            raise ConfigError(f"link.log_*_hz: {total:.0f} log packets/s exceed "
                              f"link.log_budget_pps ({self.log_budget_pps:.0f})")
        if self.setpoint_rate_hz < 30.0:
            raise ConfigError(f"link.setpoint_rate_hz: expected at least 30 Hz, got {self.setpoint_rate_hz}")
        # A loss must be seen within 0.3 s of the last packet (issue 9), and the silence that
        # declares it must hold several packets of the densest stream, or one lost packet would
        # be a false alarm (cflib's pings: 10/s when no log block is faster).
        if self.lost_timeout_s + self.monitor_period_s > MAX_DETECTION_S + 1e-9:
            raise ConfigError(f"link.lost_timeout_s + link.monitor_period_s: {self.lost_timeout_s + self.monitor_period_s:g} s "
                              f"exceed {MAX_DETECTION_S:g} s (a lost link must be seen within that)")
        densest_hz = max([PING_HZ] + [effective_log_rate(hz) for hz in rates.values()])
        if self.lost_timeout_s * densest_hz < MIN_PACKETS_IN_SILENCE:
            raise ConfigError(f"link.lost_timeout_s: {self.lost_timeout_s:g} s holds fewer than "
                              f"{MIN_PACKETS_IN_SILENCE} packets of the densest stream ({densest_hz:g}/s): "
                              f"one lost packet would declare the link lost (raise log_state_hz or the timeout)")
        if self.reconnect_window_s < self.lost_timeout_s:
            raise ConfigError(f"link.reconnect_window_s: expected at least link.lost_timeout_s "
                              f"({self.lost_timeout_s:g} s), got {self.reconnect_window_s:g}")


def log_period_ms(hz: float) -> int:
    """cflib sends period_in_ms // 10 (×10 ms in the firmware)."""
    return int(round(1000.0 / hz / 10.0)) * 10


def effective_log_rate(hz: float) -> float:
    """The rate a log block really runs at, once its period is rounded to 10 ms (0 = off)."""
    return 0.0 if hz <= 0 else 1000.0 / log_period_ms(hz)

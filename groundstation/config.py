"""Configuration: `configs/default.yaml` is both the defaults and the schema.

A user file is merged over the defaults. It may only set keys that exist in the defaults, with
the same type (an int is accepted where a float is expected); `RULES` adds ranges and choices.
Every problem is one `ConfigError` line naming the file, the dotted key and what was expected.

Every YAML file of the program is read by `load_yaml_file` (groundstation/yamlfile.py: bounded
size, nesting, aliases and tags; re-exported here with `ConfigError` and `quote`).
"""
from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import yaml

from groundstation.yamlfile import ConfigError, load_yaml_file, quote   # re-exported: every input file's reader

DEFAULTS_PATH = Path(__file__).resolve().parent.parent / "configs" / "default.yaml"

# Dotted key -> ("range", lo, hi) inclusive, or ("choice", {...}). Keys not listed are only
# type-checked. Add a line here when adding a constrained key to default.yaml.
RULES: dict[str, tuple] = {
    "link.connect_timeout_s": ("range", 0.1, 120.0),
    "link.connect_retries": ("range", 0, 20),
    "link.lost_timeout_s": ("range", 0.05, 0.28),
    "link.reconnect_window_s": ("range", 0.0, 10.0),
    "link.reconnect_attempt_s": ("range", 0.05, 10.0),
    "link.fast_landing_speed_mps": ("range", 0.05, 2.0),
    "link.max_yaw_error_deg": ("range", 0.5, 90.0),
    "link.max_tilt_error_deg": ("range", 0.5, 90.0),
    "link.clock_window_s": ("range", 0.1, 600.0),
    "link.clock_jump_s": ("range", 0.05, 60.0),
    "link.setpoint_rate_hz": ("range", 30.0, 200.0),
    "link.command_deadline_s": ("range", 0.02, 5.0),
    "link.hold_mode": ("choice", {"velocity", "position"}),
    "link.takeoff_speed_mps": ("range", 0.05, 2.0),
    "link.landing_speed_mps": ("range", 0.05, 2.0),
    "link.landing_stop_z_m": ("range", 0.0, 1.0),
    "link.settle_timeout_s": ("range", 0.0, 30.0),
    "link.estimator": ("choice", {1, 2, 3}),
    "link.extpos_std_m": ("range", 1e-5, 10.0),
    "link.extquat_std_rad": ("range", 1e-5, 10.0),
    "link.reset_timeout_s": ("range", 0.5, 60.0),
    "link.arming": ("choice", {"auto", "always", "never"}),
    "link.param_timeout_s": ("range", 0.05, 10.0),
    "link.log_state_hz": ("range", 0.0, 100.0),
    "link.log_battery_hz": ("range", 0.0, 100.0),
    "link.log_supervisor_hz": ("range", 0.0, 100.0),
    "link.log_radio_hz": ("range", 0.0, 100.0),
    "link.log_budget_pps": ("range", 1.0, 1000.0),
    "link.mocap_forward": ("choice", {"extpos", "extpose", "off"}),
    "link.mocap_max_age_s": ("range", 0.001, 10.0),
    "link.connect_retry_pause_s": ("range", 0.0, 10.0),
    "link.monitor_period_s": ("range", 0.005, 0.1),
    "link.ping_timeout_s": ("range", 0.05, 10.0),
    "link.ping_loss_window": ("range", 5, 10000),
    "link.ping_rtt_window": ("range", 1, 10000),
    "link.rate_window_s": ("range", 0.1, 60.0),
    "link.hold_max_age_s": ("range", 0.01, 10.0),
    "link.takeoff_tolerance_m": ("range", 0.01, 1.0),
    "link.state_max_age_s": ("range", 0.01, 10.0),
    "link.reset_window_samples": ("range", 2, 1000),
    "link.reset_var_spread_m2": ("range", 1e-9, 1.0),
    "link.reset_log_period_ms": ("range", 10, 2540),
    "link.arm_timeout_s": ("range", 0.1, 60.0),
    "link.log_start_timeout_s": ("range", 0.1, 60.0),
    "link.sim.port": ("range", 0, 65535),
    "link.sim.physics_dt_s": ("range", 0.001, 0.02),
    "link.sim.protocol_version": ("range", 4, 12),
    "link.sim.battery_flight_time_s": ("range", 1.0, 100000.0),
    "link.sim.battery_soc": ("range", 0.0, 1.0),
    "link.sim.loss_up": ("range", 0.0, 1.0),
    "link.sim.loss_down": ("range", 0.0, 1.0),
    "link.sim.latency_s": ("range", 0.0, 5.0),
    "link.sim.battery_load_sag_v": ("range", 0.0, 2.0),
    "link.sim.battery_rest_drain": ("range", 0.0, 1.0),
    "link.sim.starve_pause_s": ("range", 0.01, 10.0),
    "mocap.connect_timeout_s": ("range", 0.1, 60.0),
    "mocap.rate_min_hz": ("range", 0.0, 10000.0),
    "mocap.rate_max_hz": ("range", 0.0, 10000.0),
    "mocap.max_age_s": ("range", 0.001, 10.0),
    "mocap.mock_rate_hz": ("range", 1, 1000),
    "mocap.sim.rate_hz": ("range", 1.0, 1000.0),
    "mocap.sim.noise_m": ("range", 0.0, 1.0),
    "mocap.sim.noise_yaw_rad": ("range", 0.0, 1.0),
    "mocap.sim.latency_s": ("range", 0.0, 5.0),
    "mocap.sim.port_offset": ("range", 1, 40000),
    "camera.width_px": ("range", 16, 8192),
    "camera.height_px": ("range", 16, 8192),
    "camera.hfov_deg": ("range", 1.0, 179.0),
    "camera.rate_hz": ("range", 1.0, 1000.0),
    "camera.latency_ms": ("range", 0.0, 5000.0),
    "frontend.max_features": ("range", 8, 5000),
    "frontend.quality_level": ("range", 1e-6, 1.0),
    "frontend.min_distance_px": ("range", 0.0, 1000.0),
    "frontend.block_size": ("range", 3, 31),
    "frontend.min_eigenvalue": ("range", 0.0, 10.0),
    "frontend.selection": ("choice", {"grid", "global"}),
    "frontend.grid_cols": ("range", 1, 64),
    "frontend.grid_rows": ("range", 1, 64),
    "frontend.lk_window_px": ("range", 5, 101),
    "frontend.lk_levels": ("range", 0, 8),
    "frontend.lk_max_error": ("range", 0.0, 1e6),
    "frontend.ransac_model": ("choice", {"fundamental", "homography"}),
    "frontend.ransac_threshold_px": ("range", 0.01, 50.0),
    "frontend.ransac_confidence": ("range", 0.5, 0.99999),
    "frontend.overlap": ("choice", {"auto", "always", "never"}),
    "apf.theta_cs_hat_deg": ("range", 0.0, 360.0),
    "apf.r_px": ("range", 0.0, 10000.0),
    "apf.s_px": ("range", 1e-3, 10000.0),
    "apf.lam": ("range", 0.0, 1.0),
    "apf.filter_cutoff_hz": ("range", 0.0, 1000.0),
    "apf.opposed_cos": ("range", -1.0, 1.0),
    "autotune.t_min_frac": ("range", 0.0, 1.0),
    "autotune.t_max_frac": ("range", 0.0, 1.0),
    "autotune.lam_min": ("range", 0.0, 1.0),
    "autotune.lam_max": ("range", 0.0, 1.0),
    "sim_camera.rate_hz": ("range", 0.0, 1000.0),
    "sim_camera.latency_ms": ("range", 0.0, 5000.0),
    "sim_camera.latency_jitter_ms": ("range", 0.0, 1000.0),
    "sim_camera.noise_sigma": ("range", 0.0, 100.0),
    "sim_camera.exposure_ms": ("range", 0.0, 1000.0),
    "sim_camera.outside_gray": ("range", 0, 255),
    "sim_camera.min_height_m": ("range", 0.001, 10.0),
    "sim_camera.snow_signal": ("range", 0.0, 1.0),
    "sim_camera.stamp": ("choice", {"capture", "delivery"}),
    "sim_camera.mjpeg_quality": ("range", 0, 100),
    "sim_camera.luma_bandwidth_mhz": ("range", 0.1, 20.0),
    "sim_camera.chroma_bandwidth_mhz": ("range", 0.1, 20.0),
    "capture.pixel_format": ("choice", {"YUYV", "MJPG", "any"}),
    "capture.width_px": ("range", 16, 8192),
    "capture.height_px": ("range", 16, 8192),
    "capture.rate_hz": ("range", 1.0, 1000.0),
    "capture.buffer_frames": ("range", 1, 32),
    "capture.deinterlace": ("choice", {"none", "field", "line-double"}),
    "capture.file_deinterlace": ("choice", {"none", "field", "line-double"}),
    "capture.rate_tolerance_frac": ("range", 0.0, 1.0),
    "capture.stall_timeout_s": ("range", 0.01, 60.0),
    "capture.reconnect_min_s": ("range", 0.001, 60.0),
    "capture.reconnect_max_s": ("range", 0.001, 600.0),
    "capture.gate.static_min_std": ("range", 0.0, 255.0),
    "capture.gate.static_min_kappa": ("range", 0.0, 1.0),
    "capture.gate.static_band_kappa": ("range", 0.0, 1.0),
    "capture.gate.static_consistent_ncc": ("range", -1.0, 1.0),
    "capture.gate.partial": ("choice", {"mask", "reject"}),
    "capture.gate.mask_margin_rows": ("range", 0, 480),
    "capture.gate.max_masked_fraction": ("range", 0.0, 1.0),
    "capture.gate.sync_min_rows": ("range", 1, 480),
    "capture.gate.sync_max_activity": ("range", 0.0, 255.0),
    "capture.gate.blank_tol": ("range", 0, 255),
    "capture.gate.blank_min_fraction": ("range", 0.0, 1.0),
    "capture.gate.blank_min_chroma": ("range", 0.0, 255.0),
    "capture.gate.blank_max_level": ("range", 0.0, 255.0),
    "capture.gate.frozen_max_diff": ("range", 0.0, 255.0),
    "capture.gate.frozen_frames": ("range", 2, 10000),
    "viz.viewer": ("choice", {"default", "none", "serve", "connect", "spawn"}),
    "viz.grpc_port": ("range", 1, 65535),
    "viz.web_port": ("range", 1, 65535),
    "viz.probe_timeout_s": ("range", 0.01, 10.0),
    "viz.port_search": ("range", 0, 1000),
    "viz.queue_size": ("range", 1, 10000),
    "viz.group_s": ("range", 0.0, 1.0),
    "viz.close_timeout_s": ("range", 0.1, 600.0),
    "viz.worker_nice": ("range", 0, 19),
    "viz.jpeg_quality": ("range", 1, 100),
    "viz.image_scale": ("range", 0.1, 1.0),
    "viz.field_cols": ("range", 1, 400),
    "viz.field_rows": ("range", 1, 400),
    "viz.charge_cols": ("range", 1, 2000),
    "viz.charge_rows": ("range", 1, 2000),
    "viz.arrow_scale_px": ("range", 1.0, 10000.0),
    "viz.trajectory_min_step_m": ("range", 0.0, 100.0),
    "viz.trajectory_max_points": ("range", 10, 1000000),
    "viz.trajectory_period_s": ("range", 0.0, 60.0),
    "viz.charge_redraw_deg": ("range", 0.0, 180.0),
    "viz.opposed_quiet_s": ("range", 0.0, 3600.0),
    "viz.texture_map_period_s": ("range", 0.0, 60.0),
    "viz.plot_batch_s": ("range", 0.0, 5.0),
    "viz.image_plane_m": ("range", 0.01, 100.0),
    "viz.floor_max_px": ("range", 16, 16384),
    "odometry.min_inliers": ("range", 3, 5000),
    "odometry.max_residual_px": ("range", 0.01, 100.0),
    "odometry.min_agree_frac": ("range", 0.0, 1.0),
    "odometry.max_speed_mps": ("range", 0.01, 100.0),
    "odometry.max_gap_s": ("range", 0.001, 10.0),
    "odometry.velocity_tau_s": ("range", 0.0, 10.0),
    "odometry.lost_accel_bias_mps2": ("range", 0.0, 10.0),
    "odometry.height_tau_s": ("range", 0.0, 10.0),
    "odometry.attitude_refine_deg": ("range", 0.0, 10.0),
    "controller.slow_radius_m": ("range", 0.0, 100.0),
    "controller.min_speed_mps": ("range", 0.0, 2.0),
    "supervisor.frame_timeout_s": ("range", 0.01, 60.0),
    "supervisor.hold_timeout_s": ("range", 0.1, 3600.0),
    "supervisor.pose_timeout_s": ("range", 0.01, 60.0),
    "supervisor.takeoff_tolerance_m": ("range", 0.01, 5.0),
    "supervisor.takeoff_timeout_s": ("range", 0.1, 600.0),
    "supervisor.land_speed_mps": ("range", 0.01, 2.0),
    "supervisor.landed_altitude_m": ("range", 0.0, 1.0),
    "supervisor.battery_land_v": ("range", 0.0, 30.0),
    "supervisor.geofence_margin_m": ("range", 0.0, 100.0),
    "supervisor.stall_time_s": ("range", 0.1, 600.0),
    "supervisor.stall_radius_m": ("range", 0.0, 100.0),
    "supervisor.stall_opposed_frac": ("range", 0.0, 1.0),
    "supervisor.stall_action": ("choice", {"replan", "report", "hold", "land"}),
    "supervisor.land_grace_s": ("range", 0.0, 60.0),
    "flight.frame_wait_s": ("range", 0.001, 1.0),
    "flight.max_flight_s": ("range", 1.0, 3600.0),
    "flight.check.watch_s": ("range", 0.2, 60.0),
    "flight.check.link_timeout_s": ("range", 0.1, 120.0),
    "flight.check.mocap_timeout_s": ("range", 0.1, 60.0),
    "flight.check.min_frame_rate_frac": ("range", 0.0, 1.0),
    "flight.check.min_gate_pass": ("range", 0.0, 1.0),
    "flight.check.max_latency_ms": ("range", 0.1, 10000.0),
    "flight.check.min_link_quality": ("range", 0.0, 100.0),
    "flight.check.min_battery_v": ("range", 0.0, 30.0),
    "log.flush_period_s": ("range", 0.05, 1.0),
    "log.video_jpeg_quality": ("range", 1, 100),
    "log.video_min_jpeg_quality": ("range", 1, 100),
    "log.video_max_kib_per_frame": ("range", 1, 100000),
    "log.video_queue_frames": ("range", 1, 10000),
    "log.viewer_image_scale": ("range", 0.05, 1.0),
    "log.viewer_jpeg_quality": ("range", 1, 100),
    "sim.dt_s": ("range", 1e-4, 0.1),
    "sim.timeout_s": ("range", 0.0, 1e5),
    "sim.timeout_base_s": ("range", 0.0, 1e5),
    "sim.timeout_factor": ("range", 0.0, 1000.0),
    "sim.vehicle_rate_hz": ("range", 0.0, 10000.0),
    "sim.height_noise_m": ("range", 0.0, 1.0),
    "sim.mocap_rate_hz": ("range", 1.0, 10000.0),
    "sim.mocap_noise_m": ("range", 0.0, 1.0),
    "sim.mocap_latency_s": ("range", 0.0, 10.0),
    "sim.reach_tolerance_m": ("range", 0.0, 100.0),
    "sim.pipeline": ("choice", {"process", "thread", "off"}),
    "navigation.planner": ("choice", {"texture", "off"}),
    "navigation.texture_map.resolution_m": ("range", 0.05, 5.0),
    "navigation.texture_map.margin_m": ("range", 0.0, 100.0),
    "navigation.texture_map.textured_rate": ("range", 0.0, 10.0),
    "navigation.texture_map.plain_min_frames": ("range", 1, 10000),
    "navigation.route.cost_textured": ("range", 0.01, 1000.0),
    "navigation.route.cost_unseen": ("range", 0.01, 1000.0),
    "navigation.route.cost_plain": ("range", 0.01, 10000.0),
    "navigation.route.cost_marked": ("range", 0.0, 100000.0),
    "navigation.route.tie_break_frac": ("range", 0.0, 1.0),
    "navigation.route.switch_margin_frac": ("range", 0.0, 0.9),
    "navigation.route.lookahead_m": ("range", 0.1, 20.0),
    "navigation.route.replan_min_frames": ("range", 1, 10000),
    "navigation.route.blind_min_m": ("range", 0.0, 100.0),
    "navigation.route.blind_lookahead_m": ("range", 0.0, 100.0),
    "navigation.route.blind_lam": ("range", 0.0, 1.0),
    "navigation.route.stall_mark_m": ("range", 0.0, 100.0),
    "navigation.route.stuck_time_s": ("range", 0.1, 600.0),
    "navigation.route.stuck_frac": ("range", 0.0, 1.0),
    "navigation.route.detour_frac": ("range", 0.0, 100.0),
}

# Choice keys that also take a YAML boolean (YAML reads a bare `off` as false): what it means.
BOOL_SPELLINGS = {"sim.pipeline": {False: "off", True: "thread"}}

# Keys holding file paths: resolved relative to the file that set them.
PATH_KEYS = {"camera.calibration"}


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return "null" if value is None else type(value).__name__


def _check_value(file: Path, key: str, default: Any, value: Any) -> Any:
    if key in BOOL_SPELLINGS and isinstance(value, bool):
        value = BOOL_SPELLINGS[key][value]
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
        if ok and not math.isfinite(value):
            raise ConfigError(f"{file}: {key}: expected a finite number, got {value}")
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, list):
        ok = isinstance(value, list)
    elif default is None:
        ok = True
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise ConfigError(f"{file}: {key}: expected {_type_name(default)}, got {_type_name(value)} ({quote(value)})")
    rule = RULES.get(key)
    if rule and rule[0] == "range" and not (rule[1] <= value <= rule[2]):
        raise ConfigError(f"{file}: {key}: expected a value in [{rule[1]}, {rule[2]}], got {quote(value)}")
    if rule and rule[0] == "choice" and value not in rule[1]:
        choices = ", ".join(map(str, sorted(rule[1])))
        raise ConfigError(f"{file}: {key}: expected one of {choices}, got {quote(value)}")
    if isinstance(default, list) and default and isinstance(default[0], list):
        shape = (len(default), len(default[0]))
        if len(value) != shape[0] or any(not isinstance(r, list) or len(r) != shape[1] for r in value):
            raise ConfigError(f"{file}: {key}: expected a {shape[0]}x{shape[1]} list of numbers")
        if not all(_is_number(x) and math.isfinite(x) for r in value for x in r):
            raise ConfigError(f"{file}: {key}: expected a {shape[0]}x{shape[1]} list of numbers")
        value = [[float(x) for x in r] for r in value]
    elif isinstance(default, list) and default and all(isinstance(x, float) for x in default):
        if len(value) != len(default) or not all(_is_number(x) and math.isfinite(x) for x in value):
            raise ConfigError(f"{file}: {key}: expected a list of {len(default)} finite numbers, got {quote(value)}")
        value = [float(x) for x in value]
    if key in PATH_KEYS and value:
        try:
            value = str((file.parent / value).resolve())
        except (OSError, ValueError) as exc:        # a NUL byte, a name too long
            raise ConfigError(f"{file}: {key}: expected a file path, got {quote(value)} "
                              f"({quote(str(exc), 60, repr_=False)})") from None
    return value


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _key_text(key: Any) -> str:
    """A mapping key as shown in a message: at most 60 characters."""
    return quote(str(key), 60, repr_=False) if isinstance(key, str) else quote(key, 60)


def _merge(file: Path, base: dict, over: Any, prefix: str) -> None:
    if not isinstance(over, dict):
        where = prefix or "top level"
        raise ConfigError(f"{file}: {where}: expected a mapping, got {_type_name(over)}")
    for key, value in over.items():
        dotted = f"{prefix}.{_key_text(key)}" if prefix else _key_text(key)
        if key not in base:
            known = ", ".join(sorted(base))
            raise ConfigError(f"{file}: {dotted}: unknown key (expected one of: {known})")
        if isinstance(base[key], dict):
            _merge(file, base[key], value, dotted)
        else:
            base[key] = _check_value(file, dotted, base[key], value)


def _check_cross(file: Path, cfg: dict) -> None:
    at = cfg["autotune"]
    if at["t_min_frac"] >= at["t_max_frac"]:
        raise ConfigError(f"{file}: autotune.t_min_frac: expected a value below autotune.t_max_frac "
                          f"({at['t_max_frac']}), got {at['t_min_frac']}")


def _resolve_defaults(raw: dict, prefix: str = "") -> None:
    for key, value in raw.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            _resolve_defaults(value, dotted)
        elif dotted in PATH_KEYS and value:
            raw[key] = str((DEFAULTS_PATH.parent / value).resolve())


def load_config(user_file: str | Path | None = None) -> dict:
    """Defaults merged with `user_file` (if given), validated. Returns a plain nested dict."""
    defaults = load_yaml_file(DEFAULTS_PATH, "configuration file")
    _resolve_defaults(defaults)
    cfg = copy.deepcopy(defaults)
    source = DEFAULTS_PATH
    if user_file is not None:
        source = Path(user_file)
        data = load_yaml_file(source, "configuration file")
        if data is not None:
            _merge(source, cfg, data, "")
    _check_cross(source, cfg)
    return cfg


def merge_over(cfg: dict, data: Any, source: str | Path, where: str = "") -> dict:
    """`data` (a mapping nested like the defaults, read from `source`) merged into `cfg` with the
    checks of a user file; `where` prefixes the dotted keys in messages (e.g. a sweep spec's
    `experiments[2].config`). Changes and returns `cfg`."""
    _merge(Path(source), cfg, data, where)
    _check_cross(Path(source), cfg)
    return cfg


def dump_config(cfg: dict) -> str:
    """The effective configuration as YAML, saved beside every run's log."""
    return yaml.safe_dump(cfg, sort_keys=False)

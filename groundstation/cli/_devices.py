"""The devices of `fly` and `check`, opened from URIs (shared by both composition roots).

- `build_sim`: the simulated Crazyflie served in this process (mock mode), at the world's start.
- `open_camera_chain`: source (the simulated camera on its own grab thread,
  drivers/sim/grabbed_camera.py, or a real one) -> `TeeCamera` (every delivered frame to the flight's video log,
  before the gate) -> `GatedCamera` (the signal gate, in mock mode too: a mock flight runs the
  code path of a real one). Returns the parts and the camera model of the delivered frames.
- `open_any_mocap`: a real system through drivers.mocap (worker process, bounded waits), or a
  simulated one through drivers.sim.mocap.
Every failure the user can fix is a UsageError (one line, exit 2) for fly; check catches them
and reports the part unhealthy.
"""
from __future__ import annotations

from groundstation.camera_model import CameraModel
from groundstation.cli import UsageError
from groundstation.cli._flight import _SimPoseAt


def parse_udp(uri: str) -> tuple[str, int]:
    try:
        host, port = uri[len("udp://"):].split(":")
        return host, int(port)
    except ValueError:
        raise UsageError(f"--uri: expected udp://HOST:PORT, got {uri!r}") from None


def build_sim(cfg: dict, uri: str, world, seed: int):
    """The simulated Crazyflie on `uri` (udp://HOST:PORT; port 0 = a free one), started."""
    from drivers.sim.crazyflie import SimCrazyflie
    host, port = parse_udp(uri)
    try:
        return SimCrazyflie.from_config(cfg, host, port, start=world.start, seed=seed).start()
    except OSError as exc:
        raise UsageError(str(exc)) from None


class TeeCamera:
    """A CameraSource that hands every frame its source delivers to `sinks` (callables; the
    video log) before returning it; counts them and keeps the last one's size and format.
    Everything else (stats, camera_model, ...) is the source's."""

    def __init__(self, source):
        self.source = source
        self.sinks: list = []
        self.frames = 0
        self.last_seq: int | None = None        # the source's own count of frames (a gap: frames it dropped as stale)
        self.last_t_s: float | None = None
        self.last_shape: tuple | None = None
        self.last_dtype: str | None = None

    def read(self, timeout_s: float):
        frame = self.source.read(timeout_s)
        if frame is not None:
            self.frames += 1
            self.last_seq, self.last_t_s = frame.seq, frame.t_s
            self.last_shape, self.last_dtype = frame.image.shape, str(frame.image.dtype)
            for sink in list(self.sinks):
                try:
                    sink(frame)
                except Exception:               # a log must never take the camera down
                    self.sinks.remove(sink)
        return frame

    def close(self) -> None:
        self.source.close()

    def __getattr__(self, name):
        return getattr(self.source, name)


def open_camera_chain(spec: str, cfg: dict, base: CameraModel, world, sim, seed: int, on_gate_event=None):
    """(tee, gated camera, CameraModel of the delivered frames, simulated source or None)."""
    from drivers.signal_gate import GatedCamera, SignalGate
    sim_source = None
    if spec == "sim":
        from drivers.sim.camera import SimCamera, SimCameraParams
        from drivers.sim.grabbed_camera import GrabbedSimCamera
        cam = SimCamera(world, base, SimCameraParams.from_config(cfg), seed=seed)
        source = sim_source = GrabbedSimCamera(cam, _SimPoseAt(sim))     # its own grab thread, as a real one
        model = base
    else:
        from drivers.camera import CaptureError, CaptureSettings, open_camera
        try:
            source = open_camera(spec, CaptureSettings.from_config(cfg), realtime=True)
        except (CaptureError, FileNotFoundError, ValueError) as exc:
            raise UsageError(f"--camera {spec}: {exc}") from None
        model = source.camera_model(base)
    tee = TeeCamera(source)
    return tee, GatedCamera(tee, SignalGate.from_config(cfg, on_event=on_gate_event)), model, sim_source


def open_any_mocap(uri: str, cfg: dict, sim):
    """The motion capture at `uri`: real (drivers.mocap) or simulated (`sim` on the simulated
    Crazyflie served here, `sim://HOST:PORT`)."""
    from drivers.mocap import MocapConfig, MocapError, open_mocap, parse_mocap_uri
    try:
        config = MocapConfig.from_config(cfg)
        if parse_mocap_uri(uri)[0] != "sim":
            return open_mocap(uri, config)
        from drivers.sim.mocap import SimMocapParams, open_sim_mocap
        return open_sim_mocap(uri, config, SimMocapParams.from_config(cfg),
                              true_pose_fn=(lambda _t: sim.true_pose()) if sim is not None else None)
    except MocapError as exc:
        raise UsageError(f"--mocap {uri}: {exc}") from None

# Defaults for every parameter of the ground station.
# This file is also the schema: a user file may only set keys that exist here, with the same
# type. Each constant says where it comes from: `paper` (Rodrigues et al., Sec. III-V) or `ours`.

camera:
  width_px: 720            # paper: 720x480 images
  height_px: 480           # paper
  hfov_deg: 120.0          # paper: 120 deg field of view (horizontal); used when no calibration
  calibration: ""          # ours: path to a ROS camera_info YAML (relative to this file); "" = ideal pinhole from hfov_deg
  rate_hz: 30.0            # paper: 30 Hz
  latency_ms: 150.0        # paper: ~150 ms image latency (analog chains: 120-180 ms; measure yours): exposure = grab - this
  # Body-to-camera rotation: camera looks down, image top toward body +x, image right toward body -y.
  R_cam_from_body: [[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]   # ours (DESIGN.md default mount)

frontend:
  max_features: 100        # paper: the 100 strongest Shi-Tomasi corners
  quality_level: 0.01      # ours: Shi-Tomasi quality relative to the strongest corner
  min_distance_px: 10.0    # ours
  block_size: 3            # ours: cornerMinEigenVal block (also used for the absolute floor)
  min_eigenvalue: 0.005    # ours: absolute corner-strength floor (noise ~3e-4, floor texture ~6e-2); 0 = off
  selection: grid          # ours: grid (spread over cells) | global (paper)
  grid_cols: 6             # ours
  grid_rows: 4             # ours
  lk_window_px: 21         # ours: pyramidal LK window
  lk_levels: 3             # ours: pyramid levels
  lk_max_error: 30.0       # ours: drop LK tracks whose error exceeds this
  ransac_model: fundamental  # paper: fundamental (8-point) | homography (ours, a flat floor)
  ransac_threshold_px: 1.0   # ours
  ransac_confidence: 0.99    # ours
  overlap: auto            # ours: auto | always | never: detect frame k on a worker thread while LK tracks k-1 -> k (same corners and inliers; ~0.7x the wall time with a core to spare, slower when the other core is busy: auto probes both ways and keeps the faster)

apf:
  theta_cs_hat_deg: 60.0   # paper: 60 deg in simulation (30 deg in flights)
  r_px: 50.0               # paper
  s_px: 150.0              # paper
  lam: 0.4                 # paper: 0.4 in simulation (0.45 in flights)
  filter_cutoff_hz: 20.0   # paper: first-order low-pass on the feature-driven action
  opposed_cos: -0.8        # ours: navigator status OPPOSED when cos(angle(v_f, v_g)) is below this (v_f within ~37 deg of -v_g: the paper's local-minimum signature, Sec. VI)

autotune:
  enabled: false           # ours: off = fixed apf.lam (paper's main experiments)
  t_min_frac: 0.25         # paper: T_min = 25 % of the features asked per frame
  t_max_frac: 0.90         # paper: T_max = 90 %
  lam_min: 0.3             # ours: paper's lowest tested lambda, used when features are scarce
  lam_max: 0.8             # ours: mostly goal-driven when features are plentiful

navigation:                # beyond the paper (issue 11)
  planner: texture         # ours: texture (a route over the texture map aims v_g) | off (the paper's method)
  texture_map:
    resolution_m: 0.25     # ours: cell side (the 1 m footprint spans ~14 x 9 cells)
    margin_m: 4.0          # ours: extent = start, waypoints +- this, within the geofence
    textured_rate: 0.1     # ours: inliers/frame in view (3x3 cells) to be textured (texture ~0.8, plain 0)
    plain_min_frames: 10   # ours: frames in view without that before a cell is plain
  route:
    cost_textured: 1.0     # ours: cost per metre over texture
    cost_unseen: 4.0       # ours: never seen: optimistic, not free
    cost_plain: 30.0       # ours: a metre of plain floor = 30 m of texture
    cost_marked: 60.0      # ours: added where the vehicle stalled
    tie_break_frac: 0.03   # ours: right of the leg's line costs more: a symmetric fork goes left
    switch_margin_frac: 0.1  # ours: another route must be this much cheaper
    lookahead_m: 1.5       # ours: farthest aim point along the route
    replan_min_frames: 10  # ours: at most one search in this many frames
    blind_min_m: 0.25      # ours: stuck with this much plain ahead (a cell): cross blind
    blind_lookahead_m: 0.75  # ours: ...beginning this close ahead
    blind_lam: 1.0         # ours: lambda while crossing (the field would pull back)
    stall_mark_m: 0.75     # ours: a stall marks cells within this of the point this far ahead
    stuck_time_s: 2.0      # ours: stuck: over this window the vehicle moved less than...
    stuck_frac: 0.25       # ours: ...this share of what v_g asked
    detour_frac: 0.25      # ours: stuck at plain floor: a way round costing more is not tried

capture:
  device: /dev/video0      # ours: /dev/videoN, an index ("0"), a fragment of the device name ("usb2.0 pc cam"), or file:PATH
  pixel_format: YUYV       # ours: YUYV (EasyCap-class card, 720x480 NTSC 30 Hz) | MJPG (UVC receiver, 640x480 60 Hz) | any
  width_px: 720            # paper: 720x480 images
  height_px: 480           # paper
  rate_hz: 30.0            # paper: 30 Hz (also the pace of an image folder replayed in real time)
  buffer_frames: 1         # ours: CAP_PROP_BUFFERSIZE; 1 plus the grab thread = only the newest frame
  deinterlace: field       # ours: none | field (keep one 240-line field, intrinsics scaled) | line-double
  file_deinterlace: none   # ours: the same for file: sources (a recording replays as recorded; field for raw interlaced ones)
  rate_tolerance_frac: 0.05  # ours: a device reporting a rate within this share of rate_hz is accepted (NTSC 29.97 for 30)
  stall_timeout_s: 0.5     # ours: an open device silent this long counts as lost (about 15 periods at 30 Hz)
  reconnect_min_s: 0.1     # ours: first retry after a loss; the wait doubles after each failed retry
  reconnect_max_s: 2.0     # ours: longest wait between retries
  gate:
    enabled: true                 # ours: reject static / blank / rolling / frozen frames before the front end, mask rows hit by interference
    static_min_std: 12.0          # ours: line-independent noise [grey levels] below this is never static (white noise of std 12 has corners at ~the front end's 0.005 floor)
    static_min_kappa: 0.6         # ours: frame is static when the loud bands' median noise-likeness is at least this (floors measured 0.1-0.5, weak signal half static 0.7-0.8)
    static_band_kappa: 0.8        # ours: a band of rows this noise-like is hit (static ~0.85-1.0; fine textures measured up to 0.72)
    static_consistent_ncc: 0.75   # ours: ...unless its row profiles agree with the previous frame's this well (moving floors ~0.9, static < 0.7)
    partial: mask                 # ours: mask (rows hit by interference are masked out of detection) | reject (the whole frame)
    mask_margin_rows: 8           # ours: rows masked above and below a hit band (at 480 rows; scaled with the height)
    max_masked_fraction: 0.5      # ours: a frame with more of its rows hit is rejected as snow
    sync_min_rows: 4              # ours: rows of black bar (at 480 rows) that mark a rolling picture (NTSC's blanking is 45 of 525 lines)
    sync_max_activity: 2.0        # ours: mean |difference| along a bar row [grey levels]: blanking is flat
    blank_tol: 3                  # ours: grey levels per channel around the screen's colour, after an 8x8 average (analog noise on the screen averages away)
    blank_min_fraction: 0.85      # ours: share of 8x8 blocks of that colour (an OSD text may cover the rest)
    blank_min_chroma: 80.0        # ours: a uniform colour is a screen when saturated (receiver blue screens: ~200)...
    blank_max_level: 24.0         # ours: ...or black (also the level of a rolling picture's bar); a plain grey floor stays valid
    frozen_max_diff: 0.5          # ours: mean |difference| to the previous frame [levels]; fresh analog noise gives > 1
    frozen_frames: 2              # ours: rejected once unchanged this many frames in a row (2 = every exact repeat)

viz:
  viewer: default          # ours: default (none for sim, serve for fly/replay) | none | serve | connect | spawn
  grpc_port: 9876          # ours: port of the gRPC server the app hosts (serve/spawn); next free one if taken
  bind_ip: 127.0.0.1       # ours: local only; 0.0.0.0 only when the operator asks for it
  connect_url: rerun+http://127.0.0.1:9876/proxy   # ours: viewer for --viewer connect (TCP-probed first)
  memory_limit: 512MiB     # ours: server-side buffer for late viewers; the oldest data is dropped beyond it
  web_viewer: false        # ours: also serve the bundled web viewer (serve/spawn)
  web_port: 9090           # ours: HTTP port of the web viewer
  probe_timeout_s: 0.3     # ours: TCP probe of a viewer port before connecting
  port_search: 10          # ours: when grpc_port is taken (often by a viewer), try this many ports above it
  queue_size: 16           # ours: records waiting for the viz worker; the oldest is dropped when full
  group_s: 0.2             # ours: the worker logs the records of this much time in a row and sends their rows as one chunk per entity (warm caches, fewer calls: ~0.5 ms less CPU a frame); the view is as late as Rerun's batcher tick (0.2 s) made it before; 0 = each record at once
  close_timeout_s: 5.0     # ours: longest wait at close for the worker to drain and flush
  worker_nice: 5           # ours: the viz worker (and Rerun's threads) run this much nicer than the loop (5: still ~25 % of a contended core, 3x its need); 0 = same priority
  jpeg_quality: 75         # ours: camera image as JPEG (~0.6 ms, 20-70 KiB a frame; raw is 1 MB)
  image_scale: 1.0         # ours: camera image resolution sent to the viewer (0.5: a quarter of the pixels, cheaper on slow machines)
  field_cols: 24           # ours: potential-field map grid (paper Fig. 5c), 30 px cells at 720x480
  field_rows: 16           # ours
  charge_cols: 90          # ours: charge map grid (paper Fig. 5b), 8 px cells at 720x480
  charge_rows: 60          # ours
  arrow_scale_px: 120.0    # ours: drawn length of a unit velocity (v_g, v_f, v) on the image
  trajectory_min_step_m: 0.02    # ours: a trajectory point is added after moving this far
  trajectory_max_points: 2000    # ours: the trajectory is thinned to half when it grows past this
  trajectory_period_s: 0.2       # ours: the trajectory is re-sent at most this often (a strip of up to 2000 points; at once when tracking changes)
  charge_redraw_deg: 2.0   # ours: the charge map and θ̂_cs segment (functions of the goal direction alone) are re-sent after it turns this much
  texture_map_period_s: 0.5  # ours: world/texture_map is re-sent at most this often
  plot_batch_s: 0.25       # ours: the plots' samples are sent in columns spanning this much capture time (one call per series, not one per frame; every sample kept, at most this late)
  opposed_quiet_s: 2.0     # ours: the OPPOSED status flickers near a local minimum: its log warning comes at most this often
  image_plane_m: 0.3       # ours: distance of the image plane from the camera in the 3D view
  floor_max_px: 1024       # ours: the floor picture is downscaled to at most this many pixels a side (3D view only)

odometry:
  min_inliers: 15          # ours: a frame is tracked when at least this many inliers agree on the motion
  max_residual_px: 2.0     # ours: reprojection residual [px] under which an inlier agrees with the estimate
  min_agree_frac: 0.6      # ours: share of the inliers that must agree (consistency)
  max_speed_mps: 2.0       # ours: an implied speed above this is inconsistent (the vehicle tops out at 1 m/s)
  max_gap_s: 0.5           # ours: frames further apart than this are not chained
  velocity_tau_s: 0.1      # ours: smoothing time constant of the tracked velocity [s]
  lost_accel_bias_mps2: 0.01   # ours: per-axis std of the accelerometer bias while lost (inertial-only drift ~ b t^2 / 2)
  height_tau_s: 0.3        # ours: smoothing of the vehicle's height measurement [s] (its noise would read as scale change)
  attitude_refine_deg: 2.0 # ours: the image may correct a mis-timed attitude by up to this when the inliers disagree under it (10 ms at 0.5 rad/s = 0.3 deg: > 2 px at the edge); 0 = off

controller:
  slow_radius_m: 0.5       # ours: the goal speed ramps down linearly inside this distance of a waypoint
  min_speed_mps: 0.05      # ours: floor on that ramp, so arrival (paper: within 0.15 m) is reached in finite time

supervisor:
  frame_timeout_s: 0.5     # ours: no frame this long -> HOLD (resumes when frames return)
  hold_timeout_s: 10.0     # ours: held longer than this -> LANDING
  pose_timeout_s: 0.5      # ours: the controller's pose older than this -> LANDING
  takeoff_tolerance_m: 0.1 # ours: TAKEOFF ends within this of the mission altitude
  takeoff_timeout_s: 10.0  # ours: TAKEOFF not done by then -> LANDING
  land_speed_mps: 0.3      # ours: descent rate of the landing ramp
  landed_altitude_m: 0.05  # ours: below this the vehicle is down (motors off)
  battery_land_v: 3.1      # ours: battery under this -> LANDING (when the link reports it)
  geofence_margin_m: 0.0   # ours: shrinks the mission's geofence (or the simulated floor's extent)
  stall_time_s: 5.0        # ours: STALLED when, over this window, the vehicle moved less than stall_radius_m...
  stall_radius_m: 0.2      # ours: ...
  stall_opposed_frac: 0.3  # ours: ...and at least this share of navigator steps were OPPOSED (v_f against v_g)
  stall_action: replan     # ours: replan (the planner's; else report) | report (paper) | hold | land
  land_grace_s: 2.0        # ours: a landing ends (motors off) this long after its ramp reached the floor even without a touchdown reading: never wait forever

sim:
  dt_s: 0.005              # ours: physics step of the simulated vehicle [s]
  timeout_s: 0.0           # ours: simulated-time limit; 0 = the mission's timeout_s, else timeout_base_s + timeout_factor x straight length / speed
  timeout_base_s: 30.0     # ours: room for take-off, detours and a stall the vehicle escapes
  timeout_factor: 3.0      # ours: x the nominal time of the straight path (the paper's active paths are ~10 % longer)
  start_airborne: true     # ours: start hovering at the mission altitude (the paper's simulations start in the air)
  vehicle_rate_hz: 100.0   # ours: the vehicle's own attitude / height samples, as the Crazyflie logs them (link.log_state_hz); 0 = every physics step
  height_noise_m: 0.005    # ours: noise of the vehicle's height measurement [m] (ToF-class sensor)
  mocap_rate_hz: 100.0     # ours: simulated motion capture (healthy systems: 80-120 Hz)
  mocap_noise_m: 0.001     # ours
  mocap_latency_s: 0.01    # ours
  reach_tolerance_m: 0.5   # ours: reached_goal needs the mission complete AND the true final distance within this
  stop_on_stall: false     # ours: end a run at the first STALLED event (off: some stalls are hesitations the vehicle escapes; runs then end at the timeout)
  pipeline: process        # ours: frame k+1 rendered and processed while the loop steps frame k, identical results: process = render and front end in child processes (off the GIL; the fastest measured, bench/bench_sim.py) | thread = on worker threads (true) | off = all on one thread (false); trials in worker processes always run in line

sim_camera:
  rate_hz: 0.0             # ours: capture rate of the simulated camera; 0 = camera.rate_hz (paper: 30 Hz)
  latency_ms: 150.0        # paper: ~150 ms from exposure to the ground station (the true one; the loop assumes camera.latency_ms)
  latency_jitter_ms: 2.0   # ours: std of a frame's delivery time about the chain's latency, clipped to 3 std: a USB capture delivers on its frame clock (UVC transfers, the MJPEG encoder: a few ms), the latency itself is fixed for a set-up (such chains measure 120-180 ms from one to another); 10 ms made deliveries bunch, which no capture card does
  noise_sigma: 3.0         # ours: temporal sensor noise std [grey levels], new every frame
  exposure_ms: 0.0         # ours: motion blur over this exposure before each capture; 0 = off
  outside_gray: 40         # ours: uniform dark grey seen beyond the floor
  min_height_m: 0.02       # ours: the lens is never below this (landed vehicle)
  snow_signal: 0.2         # ours: share of the picture still visible under snow
  stamp: delivery          # ours: Frame.t_s = delivery, as a PC grab thread stamps (a real flight's code path) | capture (the exposure itself, with camera.latency_ms 0: to compare)
  color: false             # ours: deliver BGR like a real capture (the floor is grey; colour carries the receiver's blue screen and chroma static)
  mjpeg_quality: 0         # ours: 0 = raw (EasyCap-class YUYV card); 1-100 = JPEG quality of a UVC receiver's MJPEG (no published figure; 80 in bench/bench_gate.py)
  luma_bandwidth_mhz: 4.2  # ours: the NTSC video band (analog static is low-passed along the line to it)
  chroma_bandwidth_mhz: 1.3  # ours: the NTSC I channel bandwidth (colour static)
  faults:                  # ours: per kind, [[t0_s, t1_s], ...] or [[t0_s, t1_s, strength], ...] sim-time intervals; strength in (0, 1], default 1 (drivers/sim/analog.py)
    dropout: []            # ours: no frame (strength: probability a frame is lost)
    snow: []               # ours: carrier lost: band-limited static over a faint picture (strength: static amplitude)
    frozen: []             # ours: the frame delivered last repeated bit for bit (strength: probability of a repeat; 1 = held)
    weak: []               # ours: weak signal: picture and static mixed (strength: share of static)
    interference: []       # ours: bands of static drifting over some rows (strength: 40 % of the rows at 1)
    sync: []               # ours: vertical sync lost: the picture rolls and the lines after the black bar bend (strength: roll speed)
    blue: []               # ours: the receiver's blue screen (strength: analog noise on it; a UVC receiver's own screen is exact)
    black: []              # ours: the receiver's black screen (the same)

flight:                    # groundstation fly (groundstation/flight.py) and groundstation check
  frame_wait_s: 0.033      # ours: longest one loop step waits for a frame (a camera period at 30 Hz); then the step runs frame-less so the watchdogs see a dead camera
  max_flight_s: 360.0      # ours: a Crazyflie 2.1 hovers ~7 min: abort and land after this long, before the battery does it
  check:                   # the pre-flight check (groundstation/cli/check.py): `groundstation check`, and fly before it takes off
    watch_s: 1.0           # ours: each part is watched this long (frames, poses, pings, log packets): 30 frames at 30 Hz, a second of mocap (its rate is over the last second)
    link_timeout_s: 5.0    # ours: check connects once with this bound (fly keeps link.connect_timeout_s and its retries)
    mocap_timeout_s: 5.0   # ours: the motion capture must answer and stream within this (its worker process is killed after: motioncapture blocks while nothing answers)
    min_frame_rate_frac: 0.8   # ours: the delivered frame rate must reach this share of camera.rate_hz (24 of 30 Hz)
    min_gate_pass: 0.9     # ours: share of the watched frames the signal gate must pass (snow, blank, frozen, sync fail it)
    max_latency_ms: 50.0   # ours: link round trip (a Crazyradio measures a few ms; more is a busy channel or USB trouble)
    min_link_quality: 80.0 # ours: link quality [%] (the radio's, else the share of pings answered)
    min_battery_v: 3.7     # ours: a resting 1S LiPo under 3.7 V has less than ~40 % left: a short flight that ends in a battery landing

log:                       # the flight log of groundstation fly: logs/<UTC date-time>_<mission>/ (ui/flightlog.py, ui/videolog.py)
  flush_period_s: 0.5      # ours: telemetry rows reach the disk at least this often (events at once): a kill -9 loses at most this much
  fsync: true              # ours: each flush is also fsync'ed, so a power cut loses no more than a kill
  video: true              # ours: camera.avi, every frame as the camera delivered it (MJPG), for groundstation replay; its encoder thread runs viz.worker_nice nicer than the loop
  video_jpeg_quality: 75   # ours: the video's best JPEG quality (46 KiB a noisy 720x480 frame over the home arena, 78 KiB over gravel)
  video_min_jpeg_quality: 40   # ours: ...lowered toward this while frames exceed video_max_kib_per_frame (ui/videolog.py)
  video_max_kib_per_frame: 44  # ours: 44 KiB x 30 Hz = 81 MB/min at most; with the recording (47.8 MB/min over arena_home, bench/bench_flight.py) the folder stays under 150 MB/min with room for busier floors (measured 120 MB/min in all)
  video_queue_frames: 60   # ours: frames waiting for the encoder (2 s at 30 Hz); a full queue drops the oldest (counted in the summary)
  viewer_image_scale: 0.5  # ours: in flights the live view and flight.rrd get the camera image at this scale (camera.avi has it whole): ~14 instead of ~50 KiB a frame
  viewer_jpeg_quality: 60  # ours: JPEG quality of that image (viz.jpeg_quality's role, for flights): 9-20 KiB a frame

link:
  uri: "radio://0/80/2M/E7E7E7E7E7"  # ours: Crazyradio channel 80, 2 Mbit/s, default address; udp://127.0.0.1:19850 = groundstation sim-crazyflie
  connect_timeout_s: 8.0   # ours: per attempt (cflib's open_link has none; a TOC download over the radio takes a few s)
  connect_retries: 2       # ours: attempts after the first
  connect_retry_pause_s: 0.2  # ours: pause between two connect attempts
  toc_cache_dir: ""        # ours: "" = the user's cache folder ($XDG_CACHE_HOME or ~/.cache)/crazyflie-avn-groundstation/toc
  lost_timeout_s: 0.2      # ours: no packet for this long = link lost: seen within lost_timeout_s + monitor_period_s <= 0.3 s; 20 state-log packets (100 Hz) and 2 pings in that time, so loss alone never trips it (max gap measured at 20 % loss each way, load ~4: 63 ms)
  monitor_period_s: 0.02   # ours: how often the silence (lost_timeout_s) and unanswered pings are checked
  reconnect_window_s: 2.0  # ours: after a loss, reopen the link until this long after the last packet (the firmware levels out 0.5 s and stops its motors 2 s after its last setpoint: no use later)
  reconnect_attempt_s: 0.5 # ours: one reopening attempt waits this long for cflib's `connected` (cflib never retransmits over UDP: a stalled attempt is abandoned, the next one starts)
  ping_timeout_s: 0.5      # ours: a ping without echo after this long counts as lost (cflib pings every 0.1 s)
  ping_loss_window: 50     # ours: ping loss is over this many last pings (5 s of cflib's 10 Hz pings)
  ping_rtt_window: 100     # ours: the round trip is the median of this many last echoes
  rate_window_s: 1.0       # ours: health rates (log, setpoints, extpos) count events over this window
  setpoint_rate_hz: 50.0   # ours: hover setpoints per second, at least 30 (the firmware watchdog levels out after 0.5 s)
  command_deadline_s: 0.3  # ours: a command older than this is replaced by a position hold (2 camera periods + latency)
  hold_mode: velocity      # ours: velocity (zero velocity at the current height) | position (position setpoint where the estimate was)
  hold_max_age_s: 0.2      # ours: a position hold needs an estimate younger than this, else the velocity hold (an old one would hold where the drone was)
  takeoff_speed_mps: 0.3   # ours: height ramp of the take-off
  takeoff_tolerance_m: 0.1 # ours: take-off waits (settle_timeout_s at most) until the estimate is this close to the height
  landing_speed_mps: 0.25  # ours: height ramp of the landing
  fast_landing_speed_mps: 0.6  # ours: height ramp of "land now" (a second Ctrl-C / SIGTERM / SIGHUP): fast, still under control (the simulated vehicle's climb limit)
  landing_stop_z_m: 0.05   # ours: stop the motors once the estimate is below this (or after settle_timeout_s)
  settle_timeout_s: 2.0    # ours: how long take-off waits to reach the height, landing to reach the floor
  state_max_age_s: 0.5     # ours: take-off and landing use an estimated height only if younger than this (else take-off ramps from 0, landing from the commanded height)
  estimator: 2             # ours: stabilizer.estimator, 2 = Kalman (needed for external position)
  extpos_std_m: 0.01       # ours: locSrv.extPosStdDev (firmware default 0.01 m; mocap is ~1 mm)
  extquat_std_rad: 0.0045  # ours: locSrv.extQuatStdDev (firmware default 4.5e-3 rad)
  reset_timeout_s: 5.0     # ours: bound on the estimator reset (cflib's reset_estimator waits forever)
  reset_window_samples: 10 # ours (cflib's reset_estimator): settled = over this many variance samples...
  reset_var_spread_m2: 0.001  # ours (cflib's reset_estimator): ...each position variance spreads less than this [m^2]
  reset_log_period_ms: 100 # ours (cflib's reset_estimator): period of the variance log block during the reset
  arming: auto             # ours: auto (arm only where the platform requires it, e.g. CF2.1 Brushless, Bolt) | always | never
  arm_timeout_s: 2.0       # ours: wait for the supervisor to report armed
  param_timeout_s: 1.0     # ours: wait for a parameter write's echo
  log_start_timeout_s: 2.0 # ours: wait for the Crazyflie to confirm the log blocks at connection
  log_state_hz: 100.0      # ours: state estimate block (position, velocity, attitude; 26 bytes; a 10 ms period); 0 = off. With the others: 100 + 2 + 10 + 2 = 114 packets/s (124 during the estimator reset's 10 Hz variance block)
  log_battery_hz: 2.0      # ours: pm.vbat, pm.state
  log_supervisor_hz: 10.0  # ours: supervisor.info
  log_radio_hz: 2.0        # ours: radio.rssi, radio.isConnected
  log_budget_pps: 200.0    # ours: ceiling on log packets/s (a 2M radio carries ~1000 packets/s both ways; leave room for setpoints and extpos)
  mocap_forward: extpos    # ours: extpos (position only; kalman.initialYaw set from mocap before the reset) | extpose (with the quaternion: only once its frame is verified, cflib issue #166) | off
  mocap_max_age_s: 0.1     # ours: poses older than this are not forwarded
  max_yaw_error_deg: 10.0  # ours: estimator yaw vs mocap: refuse to take off beyond this, land when it stays beyond in flight (10 deg turns every hover command by 10 deg: 17 % of the speed sideways, which the mocap position loop still corrects)
  max_tilt_error_deg: 10.0 # ours: estimator attitude vs mocap on the floor (angle between body z axes): refuse to take off beyond this (a quaternion in the wrong frame)
  clock_window_s: 5.0      # ours: firmware-to-host clock offset = minimum of (arrival - log tick) over this window (500 state packets; follows crystal drift)
  clock_jump_s: 1.0        # ours: a log tick this far from the estimate = the firmware clock restarted (reboot): the estimate starts afresh
  sim:                     # groundstation sim-crazyflie (drivers/sim/crazyflie/)
    host: "127.0.0.1"      # ours: bind address; loopback unless asked explicitly
    port: 19850            # ours: cflib's UDP base port (its scan covers 19850-19859)
    physics_dt_s: 0.005    # ours: fixed physics step on the monotonic clock
    protocol_version: 12   # ours: CRTP protocol reported (current firmware)
    auto_arm: true         # ours: CF2.0/2.1 auto-arm; false = arming required (CF2.1 Brushless, Bolt)
    battery_flight_time_s: 420.0  # ours: full to empty while the motors run (~7 min, a Crazyflie 2.1 hover)
    battery_soc: 1.0       # ours: state of charge at start
    battery_load_sag_v: 0.25  # ours: voltage drop while the motors run
    battery_rest_drain: 0.05  # ours: drain at rest as a fraction of the drain in flight (electronics, radio)
    starve_pause_s: 0.25   # ours: a physics thread starved longer than this pauses simulated time instead of racing to catch up
    loss_up: 0.0           # ours: fault: fraction of datagrams to the sim dropped
    loss_down: 0.0         # ours: fault: fraction of datagrams from the sim dropped
    latency_s: 0.0         # ours: fault: added one-way delay, each direction
    cut_at_s: -1.0         # ours: fault: silent link cut at this time since start; < 0 = never
    refuse_at_s: -1.0      # ours: fault: refused link cut (socket closed) at this time; < 0 = never
    seed: 0                # ours

mocap:
  uri: "sim"               # ours: optitrack://HOST | vicon://HOST | qualisys://HOST | vrpn://HOST | mock | sim | sim://HOST:PORT
  body: "cf"               # ours: rigid-body name
  connect_timeout_s: 3.0   # ours: motioncapture's connect() can block forever
  rate_min_hz: 80.0        # ours: healthy range (DESIGN.md: healthy mocap is 80-120 Hz)
  rate_max_hz: 120.0       # ours
  max_age_s: 0.05          # ours: newest pose older than this = unhealthy
  y_up: false              # ours: true for OptiTrack set-ups streaming Y-up: remap to Z-up
  mock_position_m: [0.0, 0.0, 0.0]  # ours: static pose of the `mock` backend
  mock_rate_hz: 100        # ours
  sim:                     # the simulated mocap (drivers/sim/mocap.py)
    rate_hz: 100.0         # ours
    noise_m: 0.0005        # ours: position noise std per axis (sub-mm, typical of a tuned mocap)
    noise_yaw_rad: 0.002   # ours
    latency_s: 0.01        # ours
    port_offset: 1000      # ours: sim-crazyflie serves its pose stream on its port + this (20850)
    seed: 0                # ours

# Every default of airvla_synth, in one place. Layer over it with --config configs/<name>.yaml
# and key=value arguments (dotted keys: mpc.horizon=40). Types and ranges: the dataclasses
# named in each comment.

scene: gate_left          # folder under scenes/
seed: 0                   # episode k draws from numpy Generator seeded by (seed, k)
episodes: 50              # accepted episodes to produce (the paper's count)
work_dir: null            # null -> outputs/<scene>
resolution: 256           # image size of renders and dataset videos, px: N (N x N) or W x H (96x72); match: the dataset's
splat: null               # a PLY path replacing the scene's splat source
splat_transform: null     # with splat (or a ply scene): nerfstudio dataparser_transforms.json or a 4x4 similarity JSON
                          # (T_mocap_splat / T_splat_mocap) that brings that PLY into the mocap frame
capture: null             # a folder with images/ (+ mocap.csv) replacing the scene's capture
seeds: null               # seed flights replacing the scene's seeds: (and course): a mocap CSV, a folder of CSVs or a
                          # LeRobot dataset root; several comma-separated (seeds=a.csv,b.csv) or a YAML list
fps: 10                   # dataset frame rate, Hz
control_hz: 50            # simulation / MPC rate, Hz (a multiple of fps)

render:                   # airvla_synth.render.config.RenderConfig
  backend: auto           # auto | cpu | torch | gsplat
  background: [0.0, 0.0, 0.0]

walkthrough:              # airvla_synth.reconstruct.config.WalkthroughConfig (airvla-synth capture)
  frames: 80                # images in one loop around the room
  resolution: 320x240       # capture image size, px: N (N x N) or W x H
  position_noise_m: 0.002   # mocap noise, std per axis
  rotation_noise_deg: 0.1
  inset: 0.7                # loop semi-axes / room half extents
  height_range: [0.35, 0.6] # loop heights / room height
  look_offset: 0.6          # sway of the look-at target around the room centre, m
  look_ahead_deg: 45.0      # heading turned from the target towards the direction of travel
  look_at: room             # room (the swaying target) | objects (gate, table, object, bin in turn)
  look_dwell_frames: 6      # look_at objects: frames on one object before the next
  clearance_m: 0.35         # path distance from furniture and gate, m

colmap:                   # airvla_synth.reconstruct.config.ColmapConfig
  matcher: sequential       # sequential | exhaustive
  overlap: 10               # sequential: neighbours per image
  loop: auto                # sequential: pair the end with the start too (auto: when mocap closes the loop)
  max_image_size: 1024      # SIFT on images downscaled to this longest side, px
  max_num_features: 8192
  peak_threshold: 0.0066667 # SIFT contrast threshold
  init_min_num_inliers: 100 # mapper: initial pair verified matches
  init_min_tri_angle_deg: 16.0
  abs_pose_min_num_inliers: 30  # mapper: 2D-3D inliers to register an image
  filter_max_reproj_error_px: 4.0  # mapper: drop observations reprojecting worse than this
  camera_model: auto        # auto: SIMPLE_PINHOLE with camera.json (square-pixel renders), else OPENCV
  threads: 0                # 0 = all cores
  mocap_priors: true        # mocap camera centres as position priors in bundle adjustment
  prior_position_std_m: 0.002
  # failure detection (InputError, exit 2)
  min_images: 8
  min_features: 80          # median SIFT features per image
  duplicate_px: 0.5         # median feature displacement of a near-duplicate pair, px
  max_duplicate_ratio: 0.5
  max_rotation_only_ratio: 0.6
  rotation_only_tolerance: 0.06  # 1 - s_min/s_max of K^-1 H K of a rotation-only pair
  min_baseline_ratio: 0.03  # camera-centre spread / median scene depth
  min_registered_ratio: 0.9
  focal_ratio_range: [0.5, 2.0]
  max_reprojection_px: 2.0
  max_pair_rotation_error_deg: 5.0  # two-view relative rotations vs mocap (median)
  sim3_inlier_m: 0.05
  min_sim3_inlier_ratio: 0.8
  max_sim3_rmse_m: 0.03

train:                    # airvla_synth.reconstruct.config.TrainConfig (3DGS defaults, 7k-iteration schedule)
  backend: auto             # auto (gsplat on CUDA, else torch) | torch | gsplat
  iterations: 7000
  holdout_every: 8          # views 0, 8, 16, ... are held out for PSNR / SSIM
  resolution_scale: 1.0     # capture image size x this = training size
  threads: 0                # torch CPU threads, 0 = all cores
  sh_degree: 3              # final SH degree
  sh_increase_every: 1000   # SH degree ramp-up: +1 every this many iterations
  lambda_dssim: 0.2         # loss = (1 - l) L1 + l D-SSIM
  background: random        # random (per iteration) | fixed
  background_color: [0.0, 0.0, 0.0]
  init_opacity: 0.1         # initial Gaussians from points3D.ply
  init_neighbours: 3        # initial scale = mean distance to this many nearest points
  lr:                       # TrainLearningRates
    means: 1.6e-4           # x scene extent, decaying exponentially to means_final
    means_final: 1.6e-6
    scales: 5.0e-3
    quats: 1.0e-3
    opacities: 5.0e-2
    sh_dc: 2.5e-3
    sh_rest: 1.25e-4        # sh_dc / 20
  densify:                  # TrainDensify
    start: 500
    stop: 3500
    every: 100
    grad_threshold: 2.0e-4  # mean |d loss / d mean2d| in NDC units
    size_threshold: 0.01    # x scene extent: clone at or below, split above
    prune_opacity: 0.005
    prune_size: 0.1         # x scene extent (after the first opacity reset)
    reset_every: 3000       # 0 = never
    reset_value: 0.01
    max_gaussians: 1000000

vehicle:                  # airvla_synth.dynamics.config.VehicleConfig
  # A ModalAI Starling-2-Max-class quadrotor carrying the gripper. The Starling 2 Max is a ~0.5 kg
  # take-off-weight class indoor/outdoor VOXL 2 quadrotor (ModalAI product page; the exact figure was
  # not re-checked offline for this file); the gripper + servo + mount adds ~0.15 kg -> 0.65 kg
  # all-up. k_th is the summed static thrust of the four motor/prop sets at full throttle: ~16 N, a
  # thrust-to-weight ratio of 2.5 with the gripper (hover at f_th = m g / k_th = 0.40), typical of the
  # class. Engineering estimates, not a thrust-stand curve: measure and override for a real vehicle.
  mass: 0.65              # kg, all-up with gripper
  k_th: 16.0              # N at f_th = 1
  thrust_min: 0.05        # normalised; ESCs keep props spinning (idle) in flight
  thrust_max: 0.9         # normalised; 10 % head-room left for the attitude controller
  rate_max: [6.0, 6.0, 3.0]   # rad/s roll, pitch, yaw (PX4 acro defaults are 220/220/200 deg/s)
  radius: 0.17            # m, prop-tip radius of the collision sphere

reference:                # airvla_synth.dynamics.config.ReferenceConfig
  v_max: 1.0              # m/s, indoor cruise speed for time allocation
  a_max: 2.0              # m/s^2
  min_segment_s: 0.5      # s, shortest segment
  hover_s: 3.0            # s, hover at the goal appended so episodes end hovering
  limit_margin: 0.9       # a sample is infeasible beyond this fraction of a thrust / rate limit
  retime_factor: 1.25     # stretch factor of an infeasible segment
  max_retimes: 8

mpc:                      # airvla_synth.dynamics.config.MPCConfig
  horizon: 20             # steps
  dt: 0.05                # s per step (1 s look-ahead)
  integrator_substeps: 1  # RK4 steps per MPC step
  weights:
    position: [200.0, 200.0, 300.0]
    velocity: [10.0, 10.0, 10.0]
    attitude: [20.0, 20.0, 40.0]
    thrust: 20.0
    rates: [1.0, 1.0, 1.0]
    terminal: 2.0
  hpipm_mode: speed_abs    # fastest HPIPM mode; closed-loop results equal "robust" to 1e-7
  qp_iter_max: 30
  sqp_iterations: 1       # real-time iteration
  initial_iterations: 5   # SQP iterations on a cold start
  resync_search_s: 1.0    # s either side of the reference clock searched for the sample nearest the drone
  resync_min_rate: 0.5    # a drone behind slows the reference clock to no less than this x real time
  resync_tolerance_m: 0.05  # m: resync only when the nearest sample is this much closer than the clock's
  codegen: false          # compile the QP-building function with gcc (~0.17 ms less per step; ~30 s once per machine)

simulation:               # airvla_synth.dynamics.config.SimulationConfig
  substeps: 4             # RK4 integration steps per control step
  divergence_m: 1.5       # m from the reference -> "diverged"
  divergence_tilt_deg: 80.0
  mpc_knows_params: false # the MPC predicts with the nominal vehicle (true: the plant's drawn mass / k_th); false = model mismatch, as on a real vehicle
  disturbance_observer_gain: 0.1  # 0 = off (the paper's MPC: no integral action); 0.1 per control step = ~0.2 s time constant at 50 Hz: learns the mean wind and a payload error, averages the actuation noise

disturbances:             # airvla_synth.dynamics.config.DisturbanceConfig: drawn per rollout (dynamics.disturbances.Disturbances.draw); [lo, hi] = uniform
  enabled: true           # false: nominal plant, no wind, noise or delay
  # plant mass = vehicle.mass x U(lo, hi): +-10 % of 0.65 kg = +-65 g: battery packs of the class differ
  # by +-10-20 g, a grasped object or other fingers add up to ~50 g; the MPC keeps planning with 0.65 kg
  mass_scale: [0.9, 1.1]
  # plant k_th = vehicle.k_th x U(lo, hi): thrust at a fixed normalised command follows battery voltage
  # (~V^2: a 2.5 % sag is ~5 % thrust) and prop wear; PX4's voltage compensation removes most of it
  k_th_scale: [0.95, 1.05]
  # mean world force ~ U(-w, w) per axis, N: indoor drafts (HVAC outlets, doors) and the forces the
  # paper's model leaves out: rotor drag is ~0.4 1/s x m x v horizontally (Faessler et al., RA-L 2018),
  # ~0.25 N at 1 m/s on 0.65 kg; 0.3 N is 0.05 g, a 2.7 deg lean to hold; vertical: ground/ceiling effect
  wind_mean_n: [0.3, 0.3, 0.1]
  # gusts: Ornstein-Uhlenbeck force per axis, stationary std ~ U(lo, hi) N and correlation time
  # ~ U(lo, hi) s: room-scale eddies (~1 m) drifting at ~0.5-1 m/s change over about a second
  gust_std_n: [0.0, 0.15]
  gust_time_constant_s: [0.5, 2.0]
  # Gaussian noise on the applied input per control step, std of f_th (normalised; 0.01 = 0.16 N, ESC
  # and motor response ripple) and omega_B (rad/s; 0.05 = 3 deg/s, a rate loop's tracking error in
  # flight, far above gyro noise)
  actuation_noise: [0.01, 0.05, 0.05, 0.05]
  # command delay U{lo..hi} control steps: 20-40 ms at 50 Hz, a companion computer -> flight
  # controller offboard link (MAVLink, ~10-20 ms) plus the age of the state estimate
  delay_steps: [1, 2]

randomize:                # airvla_synth.randomize.config.RandomizeConfig (airvla-synth trajectories)
  rollout: track            # track: the MPC tracks the nominal reference from the perturbed x0 (FiGS); replan: plan from x0
  recovery_prob: 0.5        # P(recovery waypoint near a gate side s ~ U{top, bottom, left, right})
  gripper_closed_prob: 0.0  # P(an episode is flown carrying: gripper closed from the start, aperture 0, command +1; the plant's mass is its usual draw)
  goal_height: [1.0, 1.5]   # h ~ U(lo, hi): hover at p_obj + (0, 0, h), p_obj = object.goal_reference (base by default), m (the paper's range)
  after_gate_radius: 0.125  # after-gate point + delta, delta uniform in the ball of this radius, m (the paper's 0.125 m)
  x0_position: [0.3, 0.3, 0.2]  # x0 half-widths around course.start_position, m
  x0_velocity: [0.3, 0.3, 0.2]  # x0 half-widths around rest, m/s (world)
  x0_yaw_deg: 10.0          # x0 yaw half-width around course.start_yaw_deg, deg
  x0_tilt_deg: 5.0          # x0 roll / pitch half-width, deg: a pilot's hand-over attitude, well inside the MPC's reach
  crossing_margin: 0.03     # crossing point uniform over the opening shrunk by vehicle.radius + this, m (0.9 m gate: +-0.25 m)
  crossing_tilt_deg: 15.0   # crossing direction yaw / pitch within +-this of the gate normal, deg
  crossing_lead: 0.2        # the path enters / leaves along that direction: waypoints 0.2 m either side of the crossing, m
  recovery_approach: 0.4    # recovery waypoint this far before the gate plane (along -normal), m
  recovery_edge_offset: 0.0 # p_bar_s: this far outwards from the opening's edge s (towards the frame), m
  recovery_buffer: 0.25     # b: p_wp = p_bar_s + b n_s, n_s pointing away from the frame: vehicle.radius 0.17 + 0.08, m
  hover_position_tol: 0.15  # accept: within this of the goal over the final window, m
  hover_speed_tol: 0.15     # accept: slower than this over the final window, m/s
  hover_window_s: 1.0       # accept: final window that must hover near the goal, s
  collision_substeps: 4     # collision checks per control interval
  max_attempts_factor: 4.0  # give up after ceil(episodes * factor) attempts
  write_rejected: true      # also write rejected/attempt_NNNNNN.json with the draws and reason
  # seed flights (seeds=<path> or the scene's seeds:, airvla_synth/randomize/seeds.py): real flights that replace the
  # scene's course as the nominal; each is cleaned, cut to start -> hover and fitted with a min-snap reference
  rollouts_per_seed: 10     # N_s: attempt k flies around seed flight (k // N_s) mod n_seeds (blocks of N_s, then again)
  seed_columns: {}          # canonical -> name in the file: time (default t), x, y, z, qw, qx, qy, qz (CSV); x, y, z, yaw (dataset state names)
  seed_max_gap_s: 0.2       # a longer time between samples is an error (shorter ones are interpolated, reported), s:
                            # 0.2 m unobserved at 1 m/s, a chord error of ~1 cm at 2 m/s^2
  seed_max_speed: 5.0       # m/s between consecutive median-filtered samples = a jump (error): above an indoor pilot's
                            # 1-2 m/s, below a 5 cm marker swap in one 100 Hz frame
  seed_outlier_m: 0.05      # a sample this far from its running median is an outlier: dropped and reported, m
  seed_outlier_deg: 20.0    # ... or its yaw this far, deg
  seed_outlier_window_s: 0.1  # running-median window, s (at least 5 samples)
  seed_smoothing_s: 0.05    # Gaussian smoothing std of the path resampled at control_hz, s (a 2 m/s^2 turn moves ~2.5 mm)
  seed_rest_speed: 0.15     # at rest: slower than this (randomize.hover_speed_tol) ...
  seed_rest_s: 0.5          # ... for this long, s; kept: the last rest before the gate -> the first rest after it
  seed_waypoint_spacing: 0.5  # initial fit waypoints every this much arc length (plus gate entry, crossing, exit), m
  seed_fit_tolerance: 0.02  # waypoints are added at the worst seed sample until the reference stays this close, m
                            # (2 cm: half the MPC's tracking RMSE under the default disturbances)
  seed_max_waypoints: 60    # error when the fit needs more
  appearance:               # airvla_synth.appearance.config.AppearanceConfig: each episode's camera look, drawn per episode
    enabled: false          # draw a look per episode, applied to every camera after the gripper is composited
    exposure_ev: [-0.5, 0.5]  # exposure x 2^ev, ev ~ U(lo, hi) (lo = hi: that value, e.g. a held-out look to evaluate)
    white_balance: [-0.15, 0.15]  # colour temperature t ~ U(lo, hi): red gain 2^t, blue 2^-t, green 1 (t > 0 warmer)
    gamma: [-0.15, 0.15]    # pixel value^(2^g), g ~ U(lo, hi)
    noise_std: [0.0, 0.02]  # sensor noise std ~ U(lo, hi), on [0, 1] values
    blur_px: [0.0, 0.8]     # Gaussian blur sigma ~ U(lo, hi), px (below 0.3: none)
    mount_mm: 3.0           # each camera's mount offset U(-this, this) per axis, mm
    mount_deg: 1.0          # each camera's mount rotation U(-this, this) about each of its axes, deg
    hfov_deg: 2.0           # each camera's horizontal field of view + U(-this, this), deg
  gate_pose:                # airvla_synth.randomize.config.GatePoseConfig: each episode's gate moved and turned (the course with it)
    enabled: false          # draw a gate pose per episode (the room's splat edited to match: airvla_synth/splats/edit.py)
    position: [0.0, 0.3, 0.1]  # offset half-widths along the scene gate's (normal, lateral, up), m
    yaw_deg: 10.0           # turn half-width about the vertical through the gate's centre, deg
    region: null            # a name of regions: draw from it instead (turns placement on; e.g. a held-out evaluation)
    regions:                # offsets along (normal, lateral, up) of the scene's gate, m, and the turn range, deg
      left: {offset_min: [-0.1, 0.6, -0.1], offset_max: [0.1, 1.0, 0.1], yaw_deg: [-20.0, 20.0]}
      right: {offset_min: [-0.1, -1.0, -0.1], offset_max: [0.1, -0.6, 0.1], yaw_deg: [-20.0, 20.0]}
      front: {offset_min: [-1.0, -0.2, -0.1], offset_max: [-0.6, 0.2, 0.1], yaw_deg: [-20.0, 20.0]}

compositing:              # airvla_synth.compositing.config.CompositingConfig
  backend: grabcut          # grabcut | sam (needs the sam extra and sam_checkpoint)
  box: [0.1, 0.6, 0.9, 1.0]  # gripper box prompt x0, y0, x1, y1 as fractions of the downward image
  sam_checkpoint: null      # local segment-anything checkpoint file (never downloaded)
  sam_model_type: vit_b     # vit_h | vit_l | vit_b, must match the checkpoint
  grabcut_iterations: 5     # GrabCut EM iterations per frame
  morph_kernel: 3           # opening element side, px, odd (0: none); enclosed holes are filled
  min_component_frac: 0.1   # drop mask components smaller than this fraction of the largest
  temporal_prior: true      # init GrabCut from the gripper-is-static-in-the-image prior of each aperture group
  prior_sure: 0.75          # prior > this: sure gripper, < 1 - this: sure background, between: GrabCut decides
  consistency_iou: 0.8      # masks with IoU below this vs their aperture group's consensus are outliers
  feather_px: 1.5           # soft inner edge of the composited gripper, px (0: hard edge)
  lookup: nearest           # nearest | blend (the two neighbouring apertures)
  apertures: [0.0, 0.25, 0.5, 0.75, 1.0]  # library entries (0 closed, 1 open) for generated frames
  frames: 30                # generated downward frames for the library, spread over the apertures
  frames_dir: null          # real downward frames + apertures.csv (file,aperture); null: generate

export:                   # airvla_synth.export.config.ExportConfig
  layout: airvla          # airvla | openpi (image = forward, wrist_image = downward, 3pov_1 = external)
  repo_id: airvla_synth/synthetic
  robot_type: airvla_quadrotor_gripper
  keys: {}                # renames after the layout: {observation.state: state, action: actions}
  match: null             # a LeRobot dataset root whose schema the export takes: fps, image keys and H x W,
                          # state / action names (mapped by name), dtypes, codec, pixel format, robot_type
  cameras: {}             # rig camera -> dataset image key, after layout and keys: {forward: observation.images.cam_high}
                          # (null: leave that camera out); with match every dataset image key must be mapped
  names: {}               # dataset dimension name -> quantity (x y z roll pitch yaw gripper pad): {my_yaw: yaw}
  action: auto            # delta (setpoint_t+1 - state_t) | absolute (setpoint_t+1) | auto (match: the dataset's data decide; else delta)
  action_ratio: 2.0       # auto: the other meaning's RMS residual must be this many times the chosen one's
  merge_with: null        # run: merge this (real) dataset with the synthetic one into <work>/training_set
  vcodec: libsvtav1       # PyAV encoder: libsvtav1 (AV1) | h264 (both CPU, both decode with pyav and torchcodec); match: one that writes the dataset's codec
  pix_fmt: yuv420p        # encoder pixel format; match: the dataset's
  crf: 30                 # video quality (lower = better, bigger)
  gop: 2                  # keyframe interval, frames (small = fast random access for training)
  preset: null            # encoder speed preset, null = LeRobot's (SVT-AV1 12; h264: x264 medium, try veryfast)
  min_frames: 50          # shorter episodes are rejected: pi0 reads 50-step action chunks
  decode_backend: pyav    # reading back: pyav needs no system ffmpeg

batch:                    # airvla_synth.batch.config.BatchConfig
  workers: auto           # --workers N: local worker processes (1 = in the driver), or Ray tasks at once; auto (= 0): one per core as memory allows, every CPU of a Ray cluster
  ray_address: null       # Ray cluster address, "local" = ray.init(); --ray ADDRESS
  in_flight_per_worker: 2 # attempts queued ahead per worker
  worker_threads: 0       # render/encode threads per worker, 0 = cores / workers

sim:                      # airvla_synth.sim.config.SimConfig (the closed-loop evaluation env, airvla_synth.sim)
  max_episode_s: 30.0       # truncate ("timeout") after this long, s; data episodes last ~8 s (ci_tiny) to ~15 s
  setpoint_coast_s: 0.3     # s: per frame the MPC tracks a ramp to the commanded setpoint that then coasts on,
                            # speed decaying with this time constant (0: stop there; see airvla_synth/sim/README.md)
  command_limits: true      # filter each frame command to the planner's limits (speed reference.v_max / limit_margin,
                            # acceleration a_max / limit_margin, yaw rate limit_margin x rate_max[2]) before the MPC
  max_step_m: 0.5           # action bound per axis and frame, m (5 m/s at 10 fps; the data's reference stays under reference.v_max)
  max_step_yaw_deg: 30.0    # yaw action bound per frame, deg (300 deg/s at 10 fps, above vehicle.rate_max[2])
  gripper_rate: 2.0         # aperture change per s towards (1 - command) / 2 (a full stroke in 0.5 s)
  goal: region              # hover anywhere over the object within randomize.goal_height (| drawn: the episode's own goal)
  payload_kg: 0.0           # kg added to the plant (the MPC is not told); > 0 turns the disturbance observer off for the episode
  payload_at: 0.0           # when: s from the start (0 = take-off) | grasp (when the gripper has closed, aperture 0)
  close_gripper_at: null    # s: a scripted gripper close from then on, whatever the policy commands (null: the policy's)

evaluate:                 # airvla_synth.evaluation.config.EvaluateConfig (airvla-synth evaluate; policy= episodes= name= are short for evaluate.*)
  policy: oracle            # oracle (tracks the episode's plan: the upper bound) | hover (holds the start: the lower bound)
                            # | replay (a finished run's dataset actions, evaluate.replay_run) | oracle_chunks
                            # | a LeRobot checkpoint folder (pretrained_model, or a lerobot-train output: its last checkpoint)
  episodes: 20              # starts flown: randomizer attempts first_attempt, first_attempt + 1, ... of the run's seed
  first_attempt: 1000000    # far from the attempts 0, 1, ... datasets are made of (a run of N episodes uses ~N x randomize.max_attempts_factor)
  starts: flyable           # flyable: skip attempts whose plan the randomizer rejects before flying (| all)
  name: null                # output folder <work>/eval/<name>; null: oracle, hover, <train dir>_<step>, ...
  video: true               # an MP4 per episode (external | forward | downward); renders every frame
  device: cpu               # torch device of a checkpoint policy
  replay_run: null          # policy: replay: the work folder of a finished run; its dataset episodes are flown open loop
  oracle_horizon_s: 1.0     # the oracle fits each frame's setpoint ramp to the plan over this look-ahead, s (the MPC's mpc.horizon x mpc.dt)
  guidance:                 # sampler guidance of a checkpoint that has it (--policy.type=airflow); null = the checkpoint's own
    enabled: null           # true: payload / tracking guidance in the flow-matching sampler (refused for a policy without it)
    mode: null              # payload (altitude loss, the paper's) | tracking (towards a reference chunk)
    lambda_z: null          # altitude loss weight (checkpoint default 0.5, the paper's)
    dz: null                # m above the current altitude (default 0.15, the paper's)
    k: null                 # gripper commands of the previous chunk for the intent (default 4, the paper's K)
    intent: null            # chunk (gripper commands and aperture, the paper's) | aperture (a scripted grasp)
    scale: null             # s0 of the guidance schedule s(t)
    schedule: null          # constant (s0) | linear (s0 (1 - t))
  execution: ensemble       # how a checkpoint's action chunks run in simulated time: ideal (time stops) | sync | async | ensemble | rtc
  execution_horizon: null   # actions of a chunk run before the next is due (sync | async | rtc: RTC's execution horizon); null: the policy's own n_action_steps / rtc_config
  latency_s: 0.1            # inference latency in simulated time, s (whole frames, rounded up) | measured (each call's wall time)
  observation_codec: dataset  # dataset: frames pass through the export's video encoder and back before the policy | raw
  scenes: null              # gate_left,gate_right: the same policy in each scene (work folders <work_dir>/<scene>), one eval.json with a row per scene and the pooled rates
dagger:                   # airvla_synth.dagger.config.DaggerConfig (airvla-synth dagger; policy= rounds= episodes= are short for dagger.*)
  policy: null              # the checkpoint round 1 flies (a LeRobot checkpoint or lerobot-train output folder)
  dataset: null             # the training set it was trained on (LeRobot root); each round's labelled frames are merged after it
  rounds: 1                 # a policy is trained after every round but the last (<work>/dagger/round_<k>/train)
  episodes: 10              # flights per round, flown with evaluate.execution, latency_s, observation_codec, starts
  first_attempt: 2000000    # round k flies the k-th `episodes` starts from here: away from the data's attempts and evaluate.first_attempt
  steps: null               # lerobot-train steps of each round's policy; null: the checkpoint's own train_config.json steps
scene_check:              # airvla_synth.authoring.config.SceneCheckConfig (airvla-synth scene check / scene init; run checks first)
  enabled: true             # run checks the scene spec against the splat before anything else (false: skip)
  views: 6                  # viewpoints in a ring around each object (gate, table, object, bin)
  resolution: 128           # check views, px: N (N x N) or W x H
  hfov_deg: 60.0
  elevation_deg: 25.0       # the views look down at the object from this elevation, deg
  view_margin: 1.15         # view distance x the distance at which the object's bounding sphere fills the view
  wall_clearance_m: 0.5     # check cameras stay this far from the walls (a splat is poor where the capture never looked from), m
  min_alpha: 0.5            # splat opacity below this at a pixel = nothing there
  depth_tolerance_m: 0.05   # a pixel agrees when |splat depth - declared depth| <= this, m
  min_within_fraction: 0.6  # an object passes with at least this fraction of its pixels agreeing (the gate: each bar and post too)
  min_part_pixels: 50       # a gate bar or post is judged alone when it covers at least this many pixels in all views
  open_faces: {bin: ["+z"]} # faces not compared (rays through them see inside): the bin's open top; a table with open sides: [+x, -x, +y, -y]
  search_m: 0.4             # the offset fit moves a position by up to this per axis, m
  search_yaw_deg: 20.0      # ... the gate's yaw by up to this, deg
  search_size: 0.4          # ... a size by up to this fraction of it
  max_offset_m: 0.06        # fail when the best-fitting position is further than this from the spec's, m
  max_yaw_deg: 4.0          # ... the best-fitting gate yaw, deg
  max_size_m: 0.06          # ... a best-fitting size, m
  min_fit_gain: 0.05        # ... and that fit raises the agreeing fraction by at least this (and halves the disagreeing one)
  fit_cap_m: 0.3            # the fit minimises the mean of min(|depth error|, this), m
  floor_inlier_m: 0.03      # floor-plane fit: RANSAC inlier distance, m
  floor_warn_deg: 2.0       # floor normal this far from +z: a warning (scene init), a failure (scene check)
  floor_error_deg: 10.0     # scene init refuses a floor this far from level (a wrong mocap axis convention, e.g. y up)
  floor_height_tolerance_m: 0.05  # scene check: the splat's floor within this of room.min[2], m

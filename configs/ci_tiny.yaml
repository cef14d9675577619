# A small room at 64 x 64 with a few episodes: what CI runs end to end.
scene: ci_tiny
episodes: 3
resolution: 64
walkthrough:
  frames: 48
  resolution: 128x96
colmap:
  threads: 1                  # deterministic: multi-threaded mapping under load returns another (equally good) model
train:                      # ~1 min on 2 idle CPU cores at 64 x 48 (the 128 x 96 capture, halved); a short
  iterations: 700             # run, so faster learning rates and densification than 3DGS' 30k schedule
  resolution_scale: 0.5
  threads: 1                # deterministic (torch's multi-threaded CPU scatter-add changes the summation order); as fast as 2 here
  sh_degree: 0                # the procedural room is view-independent
  background: fixed
  init_opacity: 0.3
  lr:
    means: 4.0e-4
    scales: 1.0e-2
    opacities: 0.1
    sh_dc: 1.0e-2
  densify:
    start: 50
    stop: 500
    every: 50
    grad_threshold: 1.0e-4
    reset_every: 0            # too short a run to recover from an opacity reset
    max_gaussians: 6000
scene_check:                # this splat (6000 Gaussians, 700 iterations at 64 x 48) is geometrically coarse: at
  depth_tolerance_m: 0.25   # the declared objects its median |depth error| is 8-15 cm (gate 85 mm, table 153,
  min_within_fraction: 0.35 # object 139, bin 108; at 0.25 m: 81 / 71 / 65 / 91 % of pixels within), so the check
  max_offset_m: 0.15        # here only catches gross errors (a gate or table 0.3 m off: caught); the default
  max_size_m: 0.15          # 5 cm tolerance is for a splat trained in full (the procedural rooms: 6-13 mm).
                            # 0.35, not 0.5: the training is chaotic at this size: capture renders differing in
                            # 35 of 1.8M uint8 values (1 LSB, a renderer change) gave the penguin 44 % / 373 mm
                            # instead of 63 % / 124 mm (gate 84 %, table 80 %, bin 95 % both times)
  max_yaw_deg: 10.0
  floor_warn_deg: 8.0       # its floor is ~130 of 2,597 opaque centres within 3 cm: the RANSAC fit's tilt spreads
                            # over 0.5-7.6 deg with the sampling alone (10 seeds x 3 point orders of one trained
                            # splat; 2 deg failed 6 in 10), so 2 deg passed or failed by luck; 8 still catches a
                            # wrong up axis (90 deg)
  min_fit_gain: 0.2         # its fits find spurious 10-15 % gains (the object, the bin); a table 0.3 m off gains 28 %
  fit_cap_m: 0.5

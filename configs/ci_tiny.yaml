# A small room at 64 x 64 with a few episodes: what CI runs end to end.
scene: ci_tiny
episodes: 3
resolution: 64
batch:
  workers: 1                  # in the driver: for 3 tiny episodes a process pool's start-up costs more than it saves
walkthrough:                # 64 frames at 128 x 96, the loop 0.91-1.95 m high (default 0.91-1.56 m): the check
  frames: 64                # looks at the table, object and bin from above (25-70 deg), and from 1.56 m the
  resolution: 128x96        # capture saw the table top 3 px tall at 64 x 48
  height_range: [0.35, 0.75]
  look_at: objects          # the heading faces the gate, table top, penguin and bin in turn (6 frames each): looking
                            # at the room centre the loop framed the table in 17 of 64 views, all from one side and
                            # 2-2.8 m away; COLMAP put 17 points on it and the splat ~50 Gaussians, whose depth then
                            # came out of the training's chaos (table fitted 0.26 m low on some seeds). Now 38 views
                            # from 4 sides, ~45 COLMAP points, ~100 Gaussians
colmap:
  threads: 1                  # deterministic: multi-threaded mapping under load returns another (equally good) model
train:                      # ~115 CPU s (1 thread) at 96 x 72 = the 128 x 96 capture x 0.75; a short run, so faster
  iterations: 1000            # learning rates and densification than 3DGS' 30k schedule. 96 x 72, not 64 x 48: there
  resolution_scale: 0.75      # a 7 cm gate bar is ~2 px wide and comes out semi-transparent, so the expected depth
                              # mixes it with the wall behind (one seed: the gate 59 % within, a bar 25 %; 84 % at 96 x 72).
                              # 1000, not 700: after 700 the gate's right bar, seen from 0.43 m by the check, still lay
                              # up to 0.56 m too deep in places (seed 4, host CPU: 59 % within; 87 % after 1000)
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
scene_check:                # this splat (6000 Gaussians, 1000 iterations at 96 x 72) is geometrically coarse: at the
  depth_tolerance_m: 0.25   # declared objects its median |depth error| is ~1-10 cm (behind the declared surface:
  max_offset_m: 0.15        # semi-transparent Gaussians), so the check here only catches gross errors (a gate 0.3 m
  max_size_m: 0.15          # or a table 0.3 m off: caught); the default 5 cm tolerance is for a splat trained in full
  max_yaw_deg: 10.0         # (the procedural rooms: 6-13 mm). min_within_fraction and the floor's 5 cm are the
                            # defaults (bench/results/ci_tiny_seeds.json, docs/benchmarks.md: seeds x CPUs)
  floor_warn_deg: 8.0       # its floor Gaussians are a ~30 cm layer; the check fits the layer's centre over the open
                            # floor (authoring/check.py: FLOOR_LAYER_M), one plane whatever the RANSAC seed, but the
                            # layer itself leans 0.4-2.3 deg on these splats (seeds 0-1, host and generic CPU); 8 still
                            # catches a wrong up axis (90 deg)
  min_fit_gain: 0.2         # its fits find spurious 10-15 % gains (the object, the bin); a table 0.3 m off gains 30 %
  fit_cap_m: 0.5

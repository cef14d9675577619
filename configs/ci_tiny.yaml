# A small room at 64 x 64 with a few episodes: what CI runs end to end.
scene: ci_tiny
episodes: 3
resolution: 64
batch:
  workers: 1                  # in the driver: for 3 tiny episodes a process pool's start-up costs more than it saves
walkthrough:                # 64 frames at 128 x 96, the loop 0.91-1.95 m high (default 0.91-1.56 m): the check
  frames: 64                # looks at the table, object and bin from above (25-70 deg), and from 1.56 m the
  resolution: 128x96        # capture saw the table top 3 px tall at 64 x 48, so its depth came out of the
  height_range: [0.35, 0.75]  # training's chaos (the same images gave 86 % within for one seed, 49 % for another)
colmap:
  threads: 1                  # deterministic: multi-threaded mapping under load returns another (equally good) model
train:                      # ~80 CPU s (1 thread) at 96 x 72 = the 128 x 96 capture x 0.75; a short run, so faster
  iterations: 700             # learning rates and densification than 3DGS' 30k schedule. 96 x 72, not 64 x 48: there
  resolution_scale: 0.75      # a 7 cm gate bar is ~2 px wide and comes out semi-transparent, so the expected depth
                              # mixes it with the wall behind (one seed: the gate 59 % within, a bar 25 %; 84 % at 96 x 72)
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
scene_check:                # this splat (6000 Gaussians, 700 iterations at 96 x 72) is geometrically coarse: at the
  depth_tolerance_m: 0.25   # declared objects its median |depth error| is 5-22 cm (behind the declared surface:
  min_within_fraction: 0.35 # semi-transparent Gaussians), so the check here only catches gross errors (a gate 0.3 m
  max_offset_m: 0.15        # off: caught); the default 5 cm tolerance is for a splat trained in full (the procedural
  max_size_m: 0.15          # rooms: 6-13 mm). Seeds 0-5, host CPU and NUMBA_CPU_NAME=generic (bench/ci_tiny_seeds.py):
                            # gate 72-85 % within, table 74-90 %, bin 90-100 %, but the gate's left bar 42-72 % and the
                            # penguin 54-80 % (it fills 83 % of its declared cylinder even in the procedural splat):
                            # 0.35, not the default 0.6, which 5 of 11 runs miss (0.5: 1 of 11). Seeds 6-9 still fail
                            # 3 of 8 runs at 0.35 (host: seeds 6 and 8 the table, fitted 0.26 m low; seed 9 the
                            # penguin; bench/results/ci_tiny_seeds_6-9.json): not yet stable for every seed
  max_yaw_deg: 10.0
  floor_warn_deg: 8.0       # its floor has few opaque centres within 3 cm, so the RANSAC fit's tilt spreads with the
                            # sampling (0.2-2.7 deg over the 11 runs above; 2 deg would pass or fail by luck); 8
                            # still catches a wrong up axis (90 deg)
  min_fit_gain: 0.2         # its fits find spurious 10-15 % gains (the object, the bin); a table 0.3 m off gains 28 %
  fit_cap_m: 0.5

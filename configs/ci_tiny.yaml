# A small room at 64 x 64 with a few episodes: what CI runs end to end.
scene: ci_tiny
episodes: 3
resolution: 64
walkthrough:
  frames: 48
  resolution: 128
train:                     # ~2 min on 2 CPU cores at 64 x 48 (the 128 x 96 capture, halved)
  iterations: 500
  resolution_scale: 0.5
  sh_degree: 0              # the procedural room is view-independent
  background: fixed
  densify:
    start: 100
    stop: 400
    every: 50
    reset_every: 0          # too short a run to recover from an opacity reset
    max_gaussians: 6000

# A small room at 64 x 64 with a few episodes: what CI runs end to end.
scene: ci_tiny
episodes: 3
resolution: 64
walkthrough:
  frames: 48
  resolution: 128
train:
  iterations: 600

# A small room for CI: the same course, shrunk, with a light procedural splat (64 x 64 renders).
name: ci_tiny
room: {min: [-1.8, -1.4, 0.0], max: [1.8, 1.4, 2.6]}
table:
  center: [1.1, 0.0, 0.25]
  size: [0.6, 0.5, 0.5]
  color: [0.55, 0.38, 0.22]
gate:
  center: [0.0, 0.0, 1.1]
  yaw_deg: 0.0
  opening: [0.8, 0.8]
  frame_width: 0.07
  frame_depth: 0.05
  color: [0.9, 0.45, 0.1]
object:
  name: penguin
  base: [1.1, 0.0, 0.5]
  height: 0.22
  radius: 0.08
bin:
  center: [1.1, -0.9, 0.15]
  size: [0.3, 0.25, 0.3]
  color: [0.1, 0.25, 0.85]
course:
  start_position: [-1.2, 0.0, 1.0]
  start_yaw_deg: 0.0
  after_gate: [0.5, 0.0, 1.2]
tasks:
  - "fly through the gate and hover above the stuffed penguin"
cameras:
  forward: {position: [0.08, 0.0, 0.02], optical_axis: [1.0, 0.0, -0.15], image_down: [0.0, 0.0, -1.0], hfov_deg: 90.0}
  downward: {position: [0.05, 0.0, -0.04], optical_axis: [0.0, 0.0, -1.0], image_down: [-1.0, 0.0, 0.0], hfov_deg: 100.0}
  external: {position: [-1.35, -0.9, 1.9], look_at: [0.0, 0.0, 1.0], hfov_deg: 90.0}  # clear of the walls: a trained splat is poor in unseen corners
splat:                       # CI covers the capture path: capture -> COLMAP -> training
  kind: capture
  path: null                 # null: render the walk-through from the procedural splat
  gaussians: 12000
  texture_seed: 2
seeds: []                    # seed flights (mocap CSVs, CSV folders, LeRobot datasets) relative to this folder; empty: the course

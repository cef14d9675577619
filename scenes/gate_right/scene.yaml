# The paper's navigation setup with the gate on the right of the room's centre line.
# World = mocap frame: z up, metres. The course runs along +x.
name: gate_right
room: {min: [-3.0, -2.5, 0.0], max: [3.0, 2.5, 3.0]}
table:                       # box: centre, full size
  center: [2.0, 0.0, 0.375]
  size: [1.2, 0.8, 0.75]
  color: [0.55, 0.38, 0.22]
gate:
  center: [0.0, -0.7, 1.25]   # centre of the opening
  yaw_deg: 0.0               # plane normal = +x, the direction of travel
  opening: [0.9, 0.9]        # clear inner width, height
  frame_width: 0.08
  frame_depth: 0.05
  color: [0.9, 0.45, 0.1]
object:                      # the stuffed animal to hover over
  name: penguin
  base: [2.0, 0.1, 0.75]
  height: 0.3
  radius: 0.1
bin:
  center: [2.0, 1.3, 0.175]
  size: [0.4, 0.3, 0.35]
  color: [0.1, 0.25, 0.85]
course:
  start_position: [-2.2, -0.3, 1.0]
  start_yaw_deg: 0.0
  after_gate: [0.8, -0.5, 1.3]
tasks:
  - "fly through the gate and hover above the stuffed penguin"
cameras:
  forward: {position: [0.08, 0.0, 0.02], optical_axis: [1.0, 0.0, -0.15], image_down: [0.0, 0.0, -1.0], hfov_deg: 90.0}
  downward: {position: [0.05, 0.0, -0.04], optical_axis: [0.0, 0.0, -1.0], image_down: [-1.0, 0.0, 0.0], hfov_deg: 100.0}
  external: {position: [-2.8, 2.3, 2.6], look_at: [0.3, -0.2, 1.0], hfov_deg: 80.0}
splat:
  kind: procedural
  path: null
  gaussians: 50000
  texture_seed: 1
seeds: []                    # seed flights (mocap CSVs, CSV folders, LeRobot datasets) relative to this folder; empty: the course

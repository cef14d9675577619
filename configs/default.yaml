# Every default of airvla_synth, in one place. Layer over it with --config configs/<name>.yaml
# and key=value arguments (dotted keys: mpc.horizon=40). Types and ranges: the dataclasses
# named in each comment.

scene: gate_left          # folder under scenes/
seed: 0                   # episode k draws from numpy Generator seeded by (seed, k)
episodes: 50              # accepted episodes to produce (the paper's count)
work_dir: null            # null -> outputs/<scene>
resolution: 256           # square image size of renders and dataset videos, px
splat: null               # a PLY path replacing the scene's splat source
capture: null             # a folder with images/ (+ mocap.csv) replacing the scene's capture
fps: 10                   # dataset frame rate, Hz
control_hz: 50            # simulation / MPC rate, Hz (a multiple of fps)

render:                   # airvla_synth.scene.config.RenderConfig
  backend: auto           # auto | cpu | torch | gsplat
  threads: 0              # CPU threads for rendering, 0 = all cores
  background: [0.0, 0.0, 0.0]

walkthrough:              # airvla_synth.scene.config.WalkthroughConfig (airvla-synth capture)
  frames: 80
  resolution: 320
  position_noise_m: 0.002
  rotation_noise_deg: 0.1

colmap:                   # airvla_synth.scene.config.ColmapConfig
  matcher: sequential
  max_image_size: 1024
  min_registered_ratio: 0.9

train:                    # airvla_synth.scene.config.TrainConfig
  backend: auto
  iterations: 3000
  holdout_every: 8

vehicle:                  # airvla_synth.dynamics.config.VehicleConfig
  mass: 0.65
  k_th: 16.0
  thrust_min: 0.0
  thrust_max: 1.0
  rate_max: [6.0, 6.0, 3.0]
  radius: 0.17

reference:                # airvla_synth.dynamics.config.ReferenceConfig
  v_max: 1.0
  a_max: 2.0

mpc:                      # airvla_synth.dynamics.config.MPCConfig
  horizon: 20
  dt: 0.05

simulation:               # airvla_synth.dynamics.config.SimulationConfig
  substeps: 4

randomize:                # airvla_synth.randomize.config.RandomizeConfig
  recovery_prob: 0.5
  goal_height: [1.0, 1.5]
  after_gate_radius: 0.125

compositing:              # airvla_synth.compositing.config.CompositingConfig
  backend: grabcut
  box: [0.3, 0.55, 0.7, 1.0]
  sam_checkpoint: null

export:                   # airvla_synth.export.config.ExportConfig
  layout: airvla
  repo_id: airvla_synth/synthetic

batch:                    # airvla_synth.pipeline.config.BatchConfig
  workers: 1
  ray_address: null

"""airvla_synth: synthetic LeRobot episodes for aerial manipulators from Gaussian splats.

Library packages: scene (spec, cameras, solids), splats (Gaussians, PLY, procedural room, drone),
render (the forward model and its backends), reconstruct (capture, COLMAP, splat training),
dynamics (quadrotor model, references, MPC, closed loop), randomize (episode plans, attempts,
acceptance, trajectory files), compositing (gripper layer, drone in the external view), export
(LeRobot), episode (one episode's frames and views), batch (attempt executors). Above them: stages
(one module per stage), commands and cli. Conventions live in `geometry`; see docs/architecture.md.
"""

__version__ = "0.1.0"

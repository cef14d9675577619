"""airvla_synth: synthetic LeRobot episodes for aerial manipulators from Gaussian splats.

Stages (each a subpackage): scene (capture, COLMAP, splat, cameras, rendering),
dynamics (quadrotor model, references, MPC, closed loop), randomize (episode plans and
acceptance), compositing (gripper layer, drone in the external view), export (LeRobot),
pipeline (end-to-end runs, batch, resume, report). Conventions live in `geometry`.
"""

__version__ = "0.1.0"

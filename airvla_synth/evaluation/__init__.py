"""Closed-loop evaluation of policies in the splat (``airvla-synth evaluate``): scripted bounds, LeRobot
checkpoints, episodes flown in `airvla_synth.sim.AirvlaEnv`, their numbers and pictures. See README.md."""

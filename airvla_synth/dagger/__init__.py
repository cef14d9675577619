"""DAgger in the splat (``airvla-synth dagger``): a policy's visited states labelled with the expert's command
(`expert`), as LeRobot episodes merged into its training set, round after round (`airvla_synth.stages.dagger`).
See README.md."""

# The paper's left-gate setup at full size: 50 episodes at 256 x 256.
scene: gate_left

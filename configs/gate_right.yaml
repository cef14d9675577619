# The paper's right-gate setup at full size: 50 episodes at 256 x 256.
scene: gate_right

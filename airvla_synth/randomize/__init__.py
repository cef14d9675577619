"""Randomized episode plans (the paper's domain randomization) and rollout acceptance."""

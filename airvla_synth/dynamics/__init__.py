"""Quadrotor model, minimum-snap references, tracking MPC and the closed-loop simulator."""

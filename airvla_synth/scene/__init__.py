"""The room: scene specs, splat I/O, procedural splats, cameras, rendering, capture, COLMAP, training."""

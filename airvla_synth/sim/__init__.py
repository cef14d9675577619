"""Closed-loop evaluation in the splat: a gymnasium env whose observations and actions are dataset frames."""

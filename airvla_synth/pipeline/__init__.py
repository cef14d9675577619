"""End-to-end runs: stage orchestration, batch over processes / Ray, resume, run report."""

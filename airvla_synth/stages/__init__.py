"""Stages: what a command or `run` calls. Each reads its inputs, calls the library, writes its artifact."""

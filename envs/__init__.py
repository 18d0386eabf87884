"""Batched robot-arm environments: scene assembly, physics backends, renderer, tasks, experts."""

"""The SO-101 arm and the HeteroMotion tasks: robot, scene, tasks, experts, env."""

"""LIBERO on the Franka Panda: scene, objects, suites, tasks, predicates, controller, experts, env."""

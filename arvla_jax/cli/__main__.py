"""`python -m arvla_jax.cli` runs the `arvla` command line."""

from arvla_jax.cli import main

main()

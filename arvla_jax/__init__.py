"""arvla-jax: recursive VLA policies trained and evaluated in batched MuJoCo / MJX worlds."""

__version__ = "0.1.0"

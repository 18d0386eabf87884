"""Drivers that compose the library: collection, ablation, pretraining-scale, joint variance, benchmarks."""

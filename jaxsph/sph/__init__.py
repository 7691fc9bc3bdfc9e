"""Weakly compressible SPH: physics terms composed into one pure step by ``step.make_model``."""

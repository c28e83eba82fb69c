"""Emulated EPOS4 cost figures (SYNC handling per drive, motor advance, lockstep cycles/s)."""

from sam_sim.epos4.bench import run

__all__ = ["run"]

"""Shared helpers for entry points: output folders, atomic files, checkpoints, run logging."""

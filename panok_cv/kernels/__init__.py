"""Compiled per-point kernels of the models (numba, cached on disk: a second process does not compile
again). Each model's per-point work is written once here; numpy only orchestrates."""

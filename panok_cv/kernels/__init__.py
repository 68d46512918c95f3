"""Compiled per-point kernels of the models (numba, cached on disk: a second process does not compile
again). Each model's per-point work is written once here; numpy only orchestrates. Importing the package
drops the caches if any kernel source changed since they were written (jit.drop_stale_caches)."""
from pathlib import Path

from .jit import drop_stale_caches, kernels_cache_folder

_CACHE = kernels_cache_folder()
if _CACHE is not None:
    drop_stale_caches(Path(__file__).resolve().parent, _CACHE)

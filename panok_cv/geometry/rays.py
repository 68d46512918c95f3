"""Rays of non-central models: origin + s * direction."""
import numpy as np


def point_on_ray_at_distance(origins, directions, distance):
    """(N, 3) point of each ray (unit directions) at ``distance`` (scalar or (N,)) from the head centre:
    the ray's exit through the sphere |x| = distance (origins inside it)."""
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    b = np.einsum("ij,ij->i", o, d)
    s = -b + np.sqrt(b * b - np.einsum("ij,ij->i", o, o) + np.asarray(distance, dtype=np.float64) ** 2)
    return o + s[:, None] * d

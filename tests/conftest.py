
import numpy as np
import pytest



@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_directions(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def seam_and_pole_directions():
    """Head-frame directions on the seam, next to it, at and next to both poles."""
    eps = [1e-12, 1e-9, 1e-6, 1e-3]
    out = [[0, 0, -1.0], [1e-300, 0, -1.0], [-1e-300, 0, -1.0]]
    for e in eps:
        out += [[np.sin(e), 0, -np.cos(e)], [-np.sin(e), 0, -np.cos(e)],
                [np.sin(e), -np.cos(e), 0], [0, np.cos(e), np.sin(e)], [np.sin(e), 0.3, -np.cos(e)]]
    v = np.array(out, dtype=np.float64)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


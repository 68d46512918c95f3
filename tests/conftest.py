
import re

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



NUMBER = re.compile(r"([-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?)")


def assert_same_text_and_numbers(a, b, rtol=1e-12, atol=1e-12):
    """Two written texts (files a program wrote twice, or a file and a fresh output) the same but for
    the last digits of their numbers: every character outside a number equal, every number within rtol
    (or atol, for numbers near zero). A float printed in full can differ in its last digits by processor
    (fused multiply-adds, vector widths, libm), so a test must not ask for the bytes."""
    pa, pb = NUMBER.split(a), NUMBER.split(b)
    assert len(pa) == len(pb), "the texts hold different numbers of numbers"
    assert pa[0::2] == pb[0::2], "the texts differ outside their numbers"
    x, y = np.array(pa[1::2], dtype=float), np.array(pb[1::2], dtype=float)
    np.testing.assert_allclose(x, y, rtol=rtol, atol=atol)

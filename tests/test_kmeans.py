import warnings

import numpy as np
import pytest

import panok_cv as pk

from panok_cv.kmeans import kmeans_segmentation, correlation_distance, choose_k, segmentation_sse
from panok_cv.errors import InputError


@pytest.fixture
def blobs(rng):
    centres = rng.normal(0, 5, (6, 3))
    return np.vstack([c + rng.normal(0, 0.5, (30, 3)) for c in centres])


def test_lowest_sse_kept_and_reproducible(blobs):
    a = kmeans_segmentation(blobs, 6, replicates=8, seed=3)
    assert a.sse == pytest.approx(min(a.replicate_sse))
    assert a.sse == pytest.approx(segmentation_sse(blobs, a.labels, a.centres, "euclidean"))
    b = kmeans_segmentation(blobs, 6, replicates=8, seed=3)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert len(a.replicate_sse) == 8


def test_replicates_are_different_starts_and_the_best_is_kept(rng):
    """On structureless data K-Means has many local minima: eight seeded starts reach several of them
    (so the replicates really are different starts), and the kept SSE is the lowest of them."""
    x = rng.uniform(size=(300, 3))
    a = kmeans_segmentation(x, 6, replicates=8, seed=5)
    assert len({round(v, 9) for v in a.replicate_sse}) > 1
    assert a.sse == pytest.approx(min(a.replicate_sse)) and a.sse < max(a.replicate_sse)
    assert a.sse == pytest.approx(segmentation_sse(x, a.labels, a.centres, "euclidean"))


def test_correlation_sse_is_eq6_computed_directly(blobs):
    seg = kmeans_segmentation(blobs, 4, distance="correlation", replicates=5, seed=1)
    xs = blobs - blobs.mean(axis=1, keepdims=True)
    xs /= np.linalg.norm(xs, axis=1, keepdims=True)
    direct = 0.0
    for x, lab in zip(xs, seg.labels):
        c = seg.centres[lab]
        r = np.corrcoef(x, c)[0, 1]   # Pearson correlation, eq. 6
        direct += (1.0 - r) ** 2
    assert seg.sse == pytest.approx(direct, rel=1e-9)
    assert correlation_distance(np.array([[1.0, 2, 3]]), np.array([2.0, 4, 6]))[0] == pytest.approx(0.0, abs=1e-15)


def test_choose_k_finds_separated_blobs(blobs):
    k, scores = choose_k(blobs, candidates=range(3, 10))
    assert k == 6 and scores[6] == max(scores.values())


def test_bad_k():
    with pytest.raises(InputError, match="at least"):
        kmeans_segmentation(np.zeros((3, 3)), 5)
    with pytest.raises(InputError, match="distance"):
        kmeans_segmentation(np.zeros((10, 3)), 2, distance="manhattan")


@pytest.mark.parametrize("seed", [2024, 7])
def test_kmeans_grid_earns_its_place(seed):
    """The paper's non-uniform grid (default k = 11) cuts the central model's held-out error by >= 20 %
    (measured 22.2 % on the bundled room, 26.3 % on seed 7)."""
    room = pk.datasets.simulate_room(seed)
    errs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        for name in ("equirect", "kmeans-grid"):
            m, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model=name)
            e = pk.geometry.wrapped_pixel_error(m.project_world(room.check.p_world), room.check.q_true, room.image_size[0])
            errs[name] = np.sqrt(np.mean(e ** 2))
    assert errs["kmeans-grid"] <= 0.8 * errs["equirect"]
    assert len(m.nodes) > 11 and m.segmentation["grid"] == "lines" and m.segmentation["k"] == 11

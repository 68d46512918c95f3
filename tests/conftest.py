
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


def assert_same_sfm_outputs(a, b, refined=False):
    """Two ``panok sfm`` output folders of one input, one run in this process and one with the per-panorama
    stages on Dask: the same files; the database's cameras, images, rigs, frames, keypoints and descriptors
    equal (read through pycolmap: SQLite's pages depend on the order rows were written); images/ and
    masks/ byte for byte (unless ``refined``: then they are rendered through each run's refined rig);
    the head poses within 1e-5. COLMAP's mapping itself is multi-threaded and not bit-reproducible from
    one run to the next even in one process (poses differ by ~1e-7 here), so poses are compared, not
    the bytes of sparse/."""
    import filecmp
    from pathlib import Path
    import pycolmap
    from panok_cv.poses import read_poses_csv
    a, b = Path(a), Path(b)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    rendered = [f for f in files if f.parts[0] in ("images", "masks")]
    assert rendered
    if not refined:
        differ = [f for f in rendered if not filecmp.cmp(a / f, b / f, shallow=False)]
        assert not differ, differ
    with pycolmap.Database.open(str(a / "database.db")) as da, pycolmap.Database.open(str(b / "database.db")) as db:
        for table in ("cameras", "rigs", "frames"):
            assert [str(x) for x in getattr(da, f"read_all_{table}")()] == \
                   [str(x) for x in getattr(db, f"read_all_{table}")()], table
        images = [(i.image_id, i.name, i.camera_id, i.frame_id) for i in da.read_all_images()]
        assert images == [(i.image_id, i.name, i.camera_id, i.frame_id) for i in db.read_all_images()]
        for image_id, *_ in images:
            assert np.array_equal(da.read_keypoints(image_id), db.read_keypoints(image_id))
            assert np.array_equal(da.read_descriptors(image_id).data, db.read_descriptors(image_id).data)
    (names_a, poses_a), (names_b, poses_b) = read_poses_csv(a / "panoramas.csv"), read_poses_csv(b / "panoramas.csv")
    assert names_a == names_b
    for pa, pb in zip(poses_a, poses_b):
        assert (pa is None) == (pb is None)
        if pa is not None:
            assert np.allclose(pa[0], pb[0], atol=1e-5) and np.allclose(pa[1], pb[1], atol=1e-5)

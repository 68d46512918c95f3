"""panok stitch: one shot's raw images through the factory file into an equirectangular panorama. The raw
images are made from a known scene on the stitching sphere (an independent texture of the direction),
so the stitched panorama must show that texture again, within interpolation error."""
import subprocess
import sys

import cv2
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.geometry import pano
from panok_cv.heads import factory_file

CONF = factory_file("ladybug5p")
SIZE = (512, 256)
REDUCTION = 4


def scene(d):
    """A smooth grey texture of the unit direction d (N, 3): 40 .. 215."""
    return 127.5 + 45 * np.sin(5.0 * d[:, 0] + 1.0) * np.cos(4.0 * d[:, 1]) + 42 * np.sin(3.0 * d[:, 2] - 2.0 * d[:, 0])


def raw_shot(cal, radius, falloff=True, dtype=np.uint8):
    """Each camera's raw image (upright portrait, reduced by REDUCTION) of the scene on the sphere of
    ``radius`` seen from its own centre, divided by the file's falloff gain (so that the correction
    undoes it)."""
    raws = []
    for cam in cal.cameras:
        cols, rows = cam.raw_size
        w, h = rows // REDUCTION, cols // REDUCTION
        x, y = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        uv = cam.raw_from_portrait(np.column_stack([x.ravel(), y.ravel()]), REDUCTION)
        o, d = cam.unproject_raw(uv)
        b = np.einsum("ij,ij->i", o, d)
        s = -b + np.sqrt(b * b - np.einsum("ij,ij->i", o, o) + radius ** 2)     # the sphere, from the centre
        p = o + s[:, None] * d
        value = scene(p / radius) / (cam.falloff_gain(uv) if falloff else 1.0)
        value = np.nan_to_num(value, nan=0.0)
        raws.append(np.clip(np.rint(value), 0, 255).astype(dtype).reshape(h, w))
    return raws


@pytest.fixture(scope="module")
def cal():
    return pk.read_ladybug_calibration(CONF)


@pytest.mark.parametrize("blend", [0.0, None])
def test_stitched_panorama_shows_the_scene(cal, blend):
    raws = raw_shot(cal, cal.stitch_radius_m)
    out = pk.stitch(cal, raws, SIZE, blend_px=blend)
    assert out.image.shape == (SIZE[1], SIZE[0], 4) and out.image.dtype == np.uint8
    u, v = np.meshgrid(np.arange(SIZE[0], dtype=float), np.arange(SIZE[1], dtype=float))
    d = pano.sphere_from_pano(np.column_stack([u.ravel(), v.ravel()]), SIZE, radius=1.0)
    want = scene(d).reshape(SIZE[1], SIZE[0])
    alpha = out.image[:, :, 3]
    seen = alpha == 255
    area = np.cos(np.deg2rad((np.arange(SIZE[1]) + 0.5) / SIZE[1] * 180 - 90))[:, None] * np.ones(SIZE[0])
    assert set(np.unique(alpha)) <= {0, 255} and 0.88 < np.sum(area * seen) / np.sum(area) < 0.95
    assert seen[0].all() and not seen[-1].any()      # the top camera sees the zenith; under the head, none
    err = np.abs(out.image[:, :, 0].astype(float) - want)[seen]
    # rounding to grey levels (0.5), the raw images' and the panorama's bilinear sampling of a smooth
    # texture at a quarter of the sensor's resolution
    assert np.percentile(err, 99) < 2.5 and np.median(err) < 0.8
    np.testing.assert_array_equal(out.image[:, :, 0], out.image[:, :, 2])   # grey raws: B = G = R


def test_seams_follow_the_nearest_axis_among_the_cameras_that_see(cal):
    raws = raw_shot(cal, cal.stitch_radius_m, falloff=False)
    out = pk.stitch(cal, raws, SIZE, blend_px=0, falloff=False)
    rng = np.random.default_rng(1)
    q = np.column_stack([rng.integers(0, SIZE[0], 3000), rng.integers(0, SIZE[1], 3000)]).astype(float)
    d = pano.sphere_from_pano(q, SIZE, radius=1.0)
    sees = np.zeros((3000, len(cal.cameras)), bool)
    for k, cam in enumerate(cal.cameras):
        uv = cam.project_raw(cal.stitch_radius_m * d)
        sees[:, k] = np.all(np.isfinite(uv), axis=1) & cam.in_raw_image(uv)
    score = np.where(sees, d @ cal.axes.T, -np.inf)
    want = np.where(sees.any(axis=1), np.argmax(score, axis=1), -1)
    got = out.owner[q[:, 1].astype(int), q[:, 0].astype(int)]
    np.testing.assert_array_equal(got, want)
    assert set(np.unique(out.owner)) == {-1, 0, 1, 2, 3, 4, 5}


def test_a_nearer_sphere_changes_the_panorama_as_parallax_says(cal):
    """Raw images of a scene on a 2 m sphere stitched on the 20 m one show it doubled or cut at seams;
    stitched on the 2 m sphere they show it again."""
    raws = raw_shot(cal, 2.0, falloff=False)
    u, v = np.meshgrid(np.arange(SIZE[0], dtype=float), np.arange(SIZE[1], dtype=float))
    want = scene(pano.sphere_from_pano(np.column_stack([u.ravel(), v.ravel()]), SIZE, radius=1.0)).reshape(SIZE[::-1])
    errors = {}
    for radius in (2.0, 20.0):
        out = pk.stitch(cal, raws, SIZE, sphere_radius=radius, blend_px=0, falloff=False)
        seen = out.image[:, :, 3] > 0
        errors[radius] = np.percentile(np.abs(out.image[:, :, 0] - want)[seen], 99)
    assert errors[2.0] < 2.5 < errors[20.0]


def test_panok_stitch_cli_and_its_bad_input(cal, tmp_path):
    raws = raw_shot(cal, cal.stitch_radius_m)
    paths = []
    for k, raw in enumerate(raws):
        paths.append(str(tmp_path / f"cam{k}.png"))
        cv2.imwrite(paths[-1], raw)
    run = lambda *args: subprocess.run([sys.executable, "-m", "panok_cv.cli", "stitch", str(CONF), *args],
                                       capture_output=True, text=True)
    out, seams = tmp_path / "pano.png", tmp_path / "seams.png"
    r = run(*paths, "-o", str(out), "--size", "512x256", "--seams", str(seams))
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.shape == (256, 512, 4)
    np.testing.assert_array_equal(img, pk.stitch(cal, raws, SIZE).image)
    s = cv2.imread(str(seams), cv2.IMREAD_UNCHANGED)
    assert s.shape == (256, 512) and set(np.unique(s)) == {0, 1, 2, 3, 4, 5, 255}
    cv2.imwrite(str(tmp_path / "small.png"), raws[0][:100])
    (tmp_path / "text.png").write_text("not an image")
    bad = {"five images": paths[:5], "a wrong size": [str(tmp_path / "small.png")] + paths[1:],
           "not an image": [str(tmp_path / "text.png")] + paths[1:],
           "a missing one": [str(tmp_path / "none.png")] + paths[1:]}
    for why, args in bad.items():
        target = tmp_path / f"bad-{why.replace(' ', '_')}.png"
        r = run(*args, "-o", str(target))
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, why
        assert not target.exists(), why
    r = run(*paths, "-o", str(tmp_path / "x.png"), "--sphere-radius", "-1")
    assert r.returncode == 2 and "--sphere-radius" in r.stderr

"""The per-panorama stages of ``panok sfm``: each panorama's virtual views and masks rendered and written,
and their SIFT features, as one batch task a panorama (panok_cv.batch: in this process or on Dask).

COLMAP's database gets its cameras (one a view) and images (view by view, the panoramas in sequence
order) from the driver before any feature exists (:func:`write_layout`), so every image's id is the
same wherever and in whatever order its features were made. Features come from COLMAP's own extractor
(``pycolmap.extract_features``: its reader, its down-scaling of large images, its masks): in this process
one call a view over every panorama (COLMAP runs one image a core); on a worker one call a view for its
panorama, into a scratch database on that worker, whose keypoints and descriptors travel back to the
driver, which writes them under the image's id. Same extractor, same images, same ids: the same
database (tests/test_sfm.py, test_raw_shots.py).
"""
import dataclasses
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from panok_cv.errors import InputError

COLMAP_LOG_LEVEL = 2               # COLMAP's own log: errors only (the stages show progress)


def read_grey(path):
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


def _write_png(path, image):
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")


@dataclasses.dataclass
class ViewsJob:
    """What every panorama of one pass needs: the views (without their samplers: rendering needs only
    each view's map and mask), where images/VIEW/NAME and masks/VIEW/NAME.png go, and each view's SIFT
    budget (None: render only)."""
    views: list
    image_dir: str
    mask_dir: str
    budgets: list = None

    @classmethod
    def of(cls, views, image_dir, mask_dir, budgets=None):
        return cls([dataclasses.replace(v, sample=None) for v in views], str(image_dir), str(mask_dir),
                   None if budgets is None else [int(b) for b in budgets])


def render_panorama(job, item):
    """Write the views and masks of one input, item = (name, source): source a panorama's path, or a raw
    shot's images' paths (a tuple: view v samples the raw image of its camera v.camera). Raises
    InputError if an input can no longer be read."""
    name, source = item
    shot = isinstance(source, (tuple, list))
    paths = tuple(source) if shot else (source,)
    images = [read_grey(p) for p in paths]
    for p, img in zip(paths, images):
        if img is None:
            raise InputError(f"{p}: can no longer be read as an image")
    image_dir, mask_dir = Path(job.image_dir), Path(job.mask_dir)
    for v in job.views:
        _write_png(image_dir / v.name / name, v.render(images[v.camera] if shot else images[0]))
        _write_png(mask_dir / v.name / f"{name}.png", v.mask)


def prepare_panorama(job, item):
    """render_panorama, then each view's SIFT features of it by COLMAP's extractor on one thread, in a
    scratch database: [(keypoints (N, 6) float32, descriptors (N, 128) uint8)] a view."""
    pycolmap.logging.minloglevel = COLMAP_LOG_LEVEL
    render_panorama(job, item)
    name = item[0]
    out = []
    with tempfile.TemporaryDirectory(prefix="panok-sift-") as scratch:
        db = Path(scratch) / "features.db"
        write_layout(db, job.views, [name])
        for v, budget in zip(job.views, job.budgets):
            extract_view(db, job.image_dir, job.mask_dir, v, [name], budget, threads=1)
        with pycolmap.Database.open(str(db)) as d:
            for v in job.views:
                image = d.read_image_with_name(f"{v.name}/{name}")
                out.append((np.asarray(d.read_keypoints(image.image_id), np.float32),
                            np.asarray(d.read_descriptors(image.image_id).data, np.uint8)))
    return out


def write_layout(db, views, names):
    """COLMAP's cameras (one a view: its model and parameters, each with its trivial rig) and images
    (VIEW/NAME, view by view, names in order) into the new database ``db``, before any feature, as COLMAP's
    reader would write them (then it finds them there and only adds features). Returns {(view name,
    name): image id}."""
    ids = {}
    with pycolmap.Database.open(str(db)) as d:
        for v in views:
            camera = pycolmap.Camera(model=v.colmap_model, width=int(v.size[0]), height=int(v.size[1]),
                                     params=[float(x) for x in v.colmap_params()])
            camera.has_prior_focal_length = True        # calibrated (what COLMAP's reader sets for given params)
            camera_id = d.write_camera(camera)
            rig = pycolmap.Rig()                      # a trivial rig a camera, as COLMAP's reader writes it
            rig.add_ref_sensor(d.read_camera(camera_id).sensor_id)
            d.write_rig(rig)
            for name in names:
                ids[v.name, name] = d.write_image(pycolmap.Image(name=f"{v.name}/{name}", camera_id=camera_id))
    return ids


def extract_view(db, image_dir, mask_dir, view, names, budget, threads=-1):
    """COLMAP's SIFT on the images VIEW/NAME of ``names`` (already in ``db`` by write_layout), with their
    masks, at most ``budget`` features an image (before COLMAP's orientation duplicates)."""
    opts = pycolmap.FeatureExtractionOptions()
    opts.sift.max_num_features = int(budget)
    opts.use_gpu = False
    opts.num_threads = int(threads)
    pycolmap.extract_features(
        db, image_dir, image_names=[f"{view.name}/{name}" for name in names],
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=pycolmap.ImageReaderOptions(camera_model=view.colmap_model,
                                                   camera_params=",".join(repr(float(x)) for x in view.colmap_params()),
                                                   mask_path=str(mask_dir)),
        extraction_options=opts, device=pycolmap.Device.cpu)


def write_features(db, ids, views, name, features):
    """One panorama's features from prepare_panorama into ``db`` under the ids of write_layout."""
    with pycolmap.Database.open(str(db)) as d:
        for v, (keypoints, descriptors) in zip(views, features):
            image_id = ids[v.name, name]
            d.write_keypoints(image_id, keypoints)
            d.write_descriptors(image_id, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, descriptors))

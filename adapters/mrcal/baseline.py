"""mrcal baselines fitted to the same control points as panok's models (mrcal.optimize, one camera, the
surveyed points held fixed), to be compared on the same splits (``panok compare``).

- ``mrcal LONLAT``: mrcal's central panoramic model (fx, fy, cx, cy) and a pose.
- ``mrcal splined``: mrcal's stereographic spline cannot cover 360 degrees (a point straight behind its
  axis projects to NaN for any fov_x_deg), so the panorama is split into one region per Ladybug camera
  (nearest nominal axis), and each region gets its own mrcal camera with full extrinsics (it may move to
  that camera's centre: the non-central part) and a LENSMODEL_SPLINED_STEREOGRAPHIC model. Its pixels
  are the panorama pixels resampled, by one fixed mapping, into a virtual stereographic image looking
  along that camera's nominal axis, so the spline only has to hold what remains; predictions go back
  through the same mapping. This is the best showing we found for mrcal on a single panorama: the
  smallest spline (Nx = Ny = 4) is best on held-out points; finer ones overfit 92 points (measured on
  the bundled room: 2.09 px at 4x4, 8.8 px at 6x6, 23 px at 8x8).
"""
import time

import cv2
import numpy as np

from panok_cv import geometry as g
from panok_cv.heads import load_head
from panok_cv.models.equirect import EquirectModel

SPLINE = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx={nx}_Ny={ny}_fov_x_deg={fov}"


def _mrcal():
    import mrcal
    return mrcal


def _optimize(intrinsics, rt_cam_ref, p_world, q, icam, lensmodel, sizes, core=True, distortions=False,
              regularization=False):
    mrcal = _mrcal()
    n = len(p_world)
    obs = np.column_stack([q, np.ones(n)])
    idx = np.column_stack([np.arange(n), icam, icam]).astype(np.int32)
    stats = mrcal.optimize(intrinsics=intrinsics, rt_cam_ref=rt_cam_ref, points=np.array(p_world, float),
                           observations_point=obs, indices_point_camintrinsics_camextrinsics=idx,
                           lensmodel=lensmodel, imagersizes=np.asarray(sizes, np.int32), Npoints_fixed=n,
                           do_optimize_intrinsics_core=core, do_optimize_intrinsics_distortions=distortions,
                           do_optimize_extrinsics=True, do_optimize_frames=False, do_apply_outlier_rejection=False,
                           do_apply_regularization=regularization, point_min_range=0.05, point_max_range=1000.0,
                           verbose=False)
    return stats


class MrcalLonlat:
    name = "mrcal LONLAT"

    def fit(self, p_world, q, image_size):
        w, h = image_size
        start = EquirectModel.fit(p_world, q, image_size).model
        self.intrinsics = np.array([[w / (2 * np.pi), h / np.pi, w / 2 - 0.5, h / 2 - 0.5]])
        self.rt = np.concatenate([start.rvec, start.tvec])[None, :].copy()
        self.size = image_size
        _optimize(self.intrinsics, self.rt, p_world, q, np.zeros(len(q), int), "LENSMODEL_LONLAT", [image_size])
        self.n_parameters = 10
        return self

    def project_world(self, p_world):
        mrcal = _mrcal()
        return mrcal.project(mrcal.transform_point_rt(self.rt[0], np.ascontiguousarray(p_world, float)),
                             "LENSMODEL_LONLAT", self.intrinsics[0])


class MrcalSplinedRegions:
    name = "mrcal splined (one per camera region)"

    def __init__(self, head="ladybug2", nx=4, ny=4, fov_deg=110, virtual_size=(800, 800)):
        self.layout = load_head(head)
        self.lensmodel = SPLINE.format(nx=nx, ny=ny, fov=fov_deg)
        self.vsize = virtual_size
        self.f = (virtual_size[0] / 2) / (2 * np.tan(np.deg2rad(fov_deg) / 4))  # stereographic focal

    def _region(self, v_head):
        axes = np.array([c.axis for c in self.layout.cameras])
        return np.argmax(v_head @ axes.T, axis=1)

    def _stereo(self, d):
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        k = 2 * self.f / (1 + d[:, 2])
        c = (np.array(self.vsize) - 1) / 2
        return np.column_stack([c[0] + k * d[:, 0], c[1] + k * d[:, 1]])

    def _pano_from_virtual(self, xy, i):
        c = (np.array(self.vsize) - 1) / 2
        a, b = (xy[:, 0] - c[0]) / (2 * self.f), (xy[:, 1] - c[1]) / (2 * self.f)
        r2 = a * a + b * b
        d = np.column_stack([2 * a, 2 * b, 1 - r2]) / (1 + r2)[:, None]
        return g.pano_from_sphere(d @ self.frames[i].T, self.size)  # camera-i frame -> head -> pixel

    def fit(self, p_world, q, image_size):
        mrcal = _mrcal()
        self.size = image_size
        start = EquirectModel.fit(p_world, q, image_size).model
        self.R0 = cv2.Rodrigues(start.rvec.reshape(3, 1))[0]   # the start pose's head frame, fixed mapping
        self.t0 = start.tvec
        self.frames = np.array([c.head_from_camera for c in self.layout.cameras])
        v = g.sphere_from_pano(q, image_size, radius=1.0)
        region = self._region(v)
        meta = mrcal.lensmodel_metadata_and_config(self.lensmodel)
        n_spline = mrcal.lensmodel_num_params(self.lensmodel) - 4
        self.cams = {}
        for i in range(len(self.frames)):
            m = region == i
            if m.sum() < 6:
                continue
            xy = self._stereo(v[m] @ self.frames[i])
            intr = np.concatenate([[self.f, self.f, (self.vsize[0] - 1) / 2, (self.vsize[1] - 1) / 2],
                                   np.zeros(n_spline)])[None, :]
            R_cam = self.frames[i].T @ self.R0
            rt = np.concatenate([cv2.Rodrigues(R_cam)[0].ravel(), self.frames[i].T @ self.t0])[None, :].copy()
            _optimize(intr, rt, p_world[m], xy, np.zeros(int(m.sum()), int), self.lensmodel, [self.vsize],
                      core=False, distortions=False)
            _optimize(intr, rt, p_world[m], xy, np.zeros(int(m.sum()), int), self.lensmodel, [self.vsize],
                      core=True, distortions=True, regularization=True)
            self.cams[i] = (intr[0].copy(), rt[0].copy())
        self.n_parameters = sum(len(intr) + 6 for intr, _ in self.cams.values())
        self.meta = meta
        return self

    def project_world(self, p_world):
        mrcal = _mrcal()
        p = np.ascontiguousarray(p_world, float)
        v_start = p @ self.R0.T + self.t0
        region = self._region(v_start / np.linalg.norm(v_start, axis=1, keepdims=True))
        out = np.full((len(p), 2), np.nan)
        for i, (intr, rt) in self.cams.items():
            m = region == i
            if m.any():
                xy = mrcal.project(mrcal.transform_point_rt(rt, p[m]), self.lensmodel, intr)
                out[m] = self._pano_from_virtual(xy, i)
        return out


BASELINES = (MrcalLonlat, MrcalSplinedRegions)


def fit_baseline(cls, p_world, q, image_size, **kw):
    t0 = time.perf_counter()
    b = cls(**kw).fit(p_world, q, image_size)
    return b, time.perf_counter() - t0

"""The rig model's accuracy on simulated rooms other than the bundled one.

Rooms with other seeds, camera offsets of 3-8 cm, stitching radii of 5-20 m and other per-camera errors,
a real Ladybug5+ geometry among them; 92 control points with 0.3 px noise per axis; the held-out RMS is
measured on the check points against their noise-free positions: against the nearest of the images the
stitched panorama shows of each (near a seam parallax can show a point twice), points in a stitching gap
left out. The fit starts from the default head (ladybug2) unless said.
Factory rooms: the REAL Ladybug5+ factory file (its lenses, domains and poses) drifted at random.
"""
import time
import warnings

import cv2
import numpy as np

from .datasets import simulate_room, CameraErrors, Drift
from .errors import PanokWarning
from .geometry import wrapped_pixel_error
from .models.equirect import EquirectModel
from .models.ladybug_rig import LadybugRigModel

OTHER_ERRORS = CameraErrors(rotation_deg=0.3, centre_m=0.003, focal_rel=0.006, k1=0.015, principal_px=1.5)
ROOMS = (  # (seed, head, ring offset m, stitch radius m, errors)
    (11, "ladybug2", 0.03, 5.0, CameraErrors()),
    (12, "ladybug2", 0.08, 20.0, CameraErrors()),
    (13, "ladybug2", 0.05, 10.0, OTHER_ERRORS),
    (14, "ladybug5p", None, 20.0, CameraErrors()),
    (15, "ladybug5p", 0.04, 8.0, OTHER_ERRORS),
    (16, "ladybug5p", 0.08, 5.0, CameraErrors()),
)


# the stress grid of the real factory file: (seed, drift, stitch radius m or None for the file's, seam origin)
FACTORY_GRID = tuple((seed, drift, radius, origin)
                     for seed, (drift, radius, origin) in enumerate(
                         [(Drift(), None, "head"), (Drift(0.3, 0.003, 0.8), None, "head"), (Drift(), 8.0, "camera"),
                          (Drift(0.3, 0.003, 0.8), 5.0, "camera"), (Drift(), None, "camera"), (Drift(0.1, 0.001, 0.2), 12.0, "head")],
                         start=500))


def heldout_errors(room, model):
    """(N,) pixel error of each check point against the nearest of its true images in the panorama (NaN
    for a point the panorama does not show)."""
    if room.head is not None and hasattr(room.head, "images_from_head"):
        R = cv2.Rodrigues(np.asarray(room.rvec, float).reshape(3, 1))[0]
        images = room.head.images_from_head(room.check.p_world @ R.T + room.tvec)
    else:
        images = room.check.q_true[:, None, :]
    q = model.project_world(room.check.p_world)
    err = np.full(images.shape[:2], np.inf)
    for k in range(images.shape[1]):
        shown = np.all(np.isfinite(images[:, k]), axis=1)
        err[shown, k] = wrapped_pixel_error(q[shown], images[shown, k], room.image_size[0])
    err = err.min(axis=1)
    err[~np.isfinite(err)] = np.nan
    return err


def factory_grid_table(grid=FACTORY_GRID, heads=("ladybug2", "ladybug5p"), noise_px=0.3, progress=None):
    """Rows of the rig model on the factory-file stress grid, one per room and starting head."""
    rows = []
    for k, (seed, drift, radius, origin) in enumerate(grid):
        if progress:
            progress(f"factory grid: room {k + 1}/{len(grid)} (seed {seed})")
        room = simulate_room(seed, head="ladybug5p-factory", noise_px=noise_px, drift=drift, stitch_radius_m=radius,
                             seam_origin=origin, n_check=300)
        for head in heads:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", PanokWarning)
                fit = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size, head=head,
                                          noise_px=noise_px)
            e = heldout_errors(room, fit.model)
            e = e[np.isfinite(e)]
            rows.append({"seed": seed, "drift": drift, "stitch_radius_m": room.head.stitch_radius_m, "seams": origin,
                         "head": head, "rig_train_px": fit.rms_px,
                         "rig_heldout_px": float(np.sqrt(np.mean(e ** 2))), "max_px": float(np.max(e)),
                         "warnings": len(caught)})
    return rows


def factory_grid_markdown(rows):
    lines = ["## The real Ladybug5+ factory file, drifted (stress grid)", "",
             "Truth: the file's real lenses and domains, each camera drifted at random within the stated rotation "
             "per axis, centre per axis and radial lens change at the sensor edge; the stitcher knows the file. "
             "92 control points, 0.3 px noise; held-out RMS against the nearest image of each of 300 check points "
             "(target <= 0.5 px).", "",
             "| seed | drift (deg, mm, px) | stitch radius (m) | seams from | start head | train (px) | held-out (px) | "
             "max (px) | warnings |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r["drift"]
        lines.append(f"| {r['seed']} | {d.rotation_deg:g}, {1000 * d.centre_m:g}, {d.lens_edge_px:g} | "
                     f"{r['stitch_radius_m']:g} | {r['seams']} | {r['head']} | {r['rig_train_px']:.3f} | "
                     f"{r['rig_heldout_px']:.3f} | {r['max_px']:.2f} | {r['warnings']} |")
    n_ok = sum(r["rig_heldout_px"] <= 0.5 for r in rows)
    return "\n".join(lines) + f"\n\n{n_ok} of {len(rows)} fits within 0.5 px held-out.\n"


def rig_accuracy_table(rooms=ROOMS, noise_px=0.3, progress=None):
    rows = []
    for k, (seed, head, offset, radius, errors) in enumerate(rooms):
        if progress:
            progress(f"rig accuracy: room {k + 1}/{len(rooms)} ({head}, seed {seed})")
        room = simulate_room(seed, head=head, offset_m=offset, stitch_radius_m=radius, errors=errors, noise_px=noise_px)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PanokWarning)
            t0 = time.perf_counter()
            rig = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size, noise_px=noise_px)
            seconds = time.perf_counter() - t0
            eq = EquirectModel.fit(room.control.p_world, room.control.q, room.image_size).model
        e_rig = heldout_errors(room, rig.model)
        e_rig = e_rig[np.isfinite(e_rig)]
        e_eq = wrapped_pixel_error(eq.project_world(room.check.p_world), room.check.q_true, room.image_size[0])
        ring = float(np.median([np.linalg.norm(c.centre) for c in room.head.nominal.cameras]))
        rows.append({"seed": seed, "head": head, "offset_m": ring, "stitch_radius_m": radius,
                     "errors": "bundled" if errors == CameraErrors() else "other",
                     "rig_train_px": rig.rms_px, "rig_heldout_px": float(np.sqrt(np.mean(e_rig ** 2))),
                     "rig_p99_px": float(np.percentile(e_rig, 99)),
                     "equirect_heldout_px": float(np.sqrt(np.mean(e_eq ** 2))), "fit_seconds": seconds})
    return rows


def rig_accuracy_markdown(rows, fmt=lambda x: f"{x:.3f}"):
    lines = ["## The non-central rig model on other simulated rooms", "",
             "Fitted from the default head (ladybug2); 92 control points, 0.3 px noise per axis; held-out RMS on "
             "check points against their noise-free positions (target <= 0.5 px).", "",
             "| seed | head | ring offset (m) | stitch radius (m) | camera errors | rig train (px) | rig held-out (px) | "
             "rig p99 (px) | equirect held-out (px) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['head']} | {r['offset_m']:.3f} | {r['stitch_radius_m']:.0f} | {r['errors']} | "
                     f"{fmt(r['rig_train_px'])} | {fmt(r['rig_heldout_px'])} | {fmt(r['rig_p99_px'])} | "
                     f"{fmt(r['equirect_heldout_px'])} |")
    return "\n".join(lines) + "\n"

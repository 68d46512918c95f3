"""The rig model's accuracy on simulated rooms other than the bundled one (issue 'non-central rig').

Rooms with other seeds, camera offsets of 3-8 cm, stitching radii of 5-20 m and other per-camera errors,
a real Ladybug5+ geometry among them; 92 control points with 0.3 px noise per axis; the held-out RMS is
measured on the check points against their noise-free positions. The fit always starts from the
default (Ladybug2) prior.
"""
import time
import warnings

import numpy as np

from .datasets import simulate_room, CameraErrors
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
        e_rig = wrapped_pixel_error(rig.model.project_world(room.check.p_world), room.check.q_true, room.image_size[0])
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
             "Fitted from the default Ladybug2 prior; 92 control points, 0.3 px noise per axis; held-out RMS on "
             "check points against their noise-free positions (target <= 0.5 px).", "",
             "| seed | head | ring offset (m) | stitch radius (m) | camera errors | rig train (px) | rig held-out (px) | "
             "rig p99 (px) | equirect held-out (px) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['head']} | {r['offset_m']:.3f} | {r['stitch_radius_m']:.0f} | {r['errors']} | "
                     f"{fmt(r['rig_train_px'])} | {fmt(r['rig_heldout_px'])} | {fmt(r['rig_p99_px'])} | "
                     f"{fmt(r['equirect_heldout_px'])} |")
    return "\n".join(lines) + "\n"

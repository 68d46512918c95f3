"""The rig model's held-out accuracy on simulated rooms (issue: reach the measurement noise).

Run: .venv/bin/python benchmarks/rig_accuracy.py   (writes benchmarks/RIG_ACCURACY.md)

Four tables: the six rooms of the demo report, a stress grid of both heads x ring offsets 3 and
8 cm x stitching radii 5 and 20 m x the bundled and larger per-camera errors, 24 rooms drawn at
random over the same ranges, and the stress grid of the REAL Ladybug5+ factory file (drifted; from the
default start and from --head ladybug5p). Fitted from the default start (no --head) unless said;
92 control points; 0.3 px noise per axis; target <= 0.5 px held-out.
"""
import itertools
import sys
from pathlib import Path

import numpy as np

from panok_cv.datasets import CameraErrors
from panok_cv.rig_accuracy import (ROOMS, OTHER_ERRORS, rig_accuracy_table, rig_accuracy_markdown, factory_grid_table,
                                   factory_grid_markdown)

LARGE = CameraErrors(rotation_deg=0.4, centre_m=0.004, focal_rel=0.01, k1=0.02, principal_px=2.0)


def stress_rooms():
    for k, (head, off, radius, errs) in enumerate(itertools.product(("ladybug2", "ladybug5p"), (0.03, 0.08),
                                                                     (5.0, 20.0), (CameraErrors(), LARGE))):
        yield (100 + k // 2, head, off, radius, errs)


def random_rooms(n=24, seed=99):
    """n rooms drawn at random: both heads, ring offsets 3-8 cm, stitching radii 5-20 m, the three error sets."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        yield (300 + k, ("ladybug2", "ladybug5p")[k % 2], float(rng.uniform(0.03, 0.08)), float(rng.uniform(5.0, 20.0)),
               (CameraErrors(), OTHER_ERRORS, LARGE)[k % 3])


def processor():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform
    return platform.processor() or platform.machine()


def main():
    say = lambda m: print(m, file=sys.stderr, flush=True)
    demo = rig_accuracy_table(ROOMS, progress=say)
    stress = rig_accuracy_table(list(stress_rooms()), progress=say)
    n_ok = sum(r["rig_heldout_px"] <= 0.5 for r in stress)
    drawn = rig_accuracy_table(list(random_rooms()), progress=say)
    heldout = np.array([r["rig_heldout_px"] for r in drawn])
    factory = factory_grid_table(progress=say)
    text = ["# Rig model accuracy on simulated rooms", "", f"One run of benchmarks/rig_accuracy.py on {processor()}.", "", rig_accuracy_markdown(demo),
            rig_accuracy_markdown(stress).replace("## The non-central rig model on other simulated rooms",
                                                  "## Stress grid ('other' = larger per-camera errors: 0.4 deg, 4 mm, 1 %, 0.02, 2 px)"),
            f"Stress grid: {n_ok} of {len(stress)} rooms within 0.5 px held-out.", "",
            rig_accuracy_markdown(drawn).replace("## The non-central rig model on other simulated rooms",
                                                 "## 24 rooms drawn at random (offsets 3-8 cm, radii 5-20 m, the three error sets)"),
            f"Random rooms: {int(np.sum(heldout <= 0.5))} of {len(drawn)} within 0.5 px held-out; mean {heldout.mean():.3f} px, "
            f"worst {heldout.max():.3f} px.", "", factory_grid_markdown(factory)]
    out = Path(__file__).resolve().parent / "RIG_ACCURACY.md"
    out.write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()

"""``panok sfm`` on rendered panorama sequences: every view mode against the truth -> benchmarks/SFM.md.

Run: .venv/bin/python benchmarks/sfm.py [--panoramas N]   (about 15 min on 2 cores)

Three sequences (8 panoramas each along a 1.2 m loop, rendered by panok_cv.datasets.sequence through a
simulated head, its calibration room simulated with the same head): the default Ladybug2-class head, a
wide-offset head (camera centres 8 cm from the head centre) and the Ladybug5+ layout. For each, the model
is calibrated as a user would (pk.calibrate, model auto, on the room's 92 control points), then
``reconstruct`` runs every view mode at its defaults, and the simulator's TRUE head (rig views, not
refined) gives the floor. Errors: panok_cv.poses.trajectory_errors against the true head poses.
"""
import argparse
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import panok_cv as pk
from panok_cv.errors import PanokWarning
from panok_cv.datasets.sequence import render_sequence, write_sequence, TrueHead
from panok_cv.poses import trajectory_errors, poses_csv_text
from panok_adapters.colmap.sfm import reconstruct, ReconstructionError

from rig_accuracy import processor

HERE = Path(__file__).resolve().parent
SEQUENCES = (  # (name, seed, render_sequence keywords)
    ("ladybug2 (default head)", 7, {"head": "ladybug2"}),
    ("wide offset (8 cm ring)", 11, {"head": "ladybug2", "offset_m": 0.08}),
    ("ladybug5p layout", 13, {"head": "ladybug5p"}),
)
RUNS = (  # (label, use the true head, reconstruct keywords)
    ("panok defaults (auto: rig, refined)", False, {}),
    ("rig, --no-refine-rig", False, {"views": "rig", "refine_rig": False}),
    ("perspective (12 views through the model)", False, {"views": "perspective"}),
    ("colmap (COLMAP's recipe)", False, {"views": "colmap"}),
    ("spherical (COLMAP EQUIRECTANGULAR)", False, {"views": "spherical"}),
    ("true head (floor)", True, {"views": "rig", "refine_rig": False}),
)


def run_sequence(name, seed, kwargs, n, work, say):
    t0 = time.perf_counter()
    seq = render_sequence(seed=seed, n_panoramas=n, **kwargs)
    folder = write_sequence(seq, work / f"seq{seed}")
    truth_csv = poses_csv_text(seq.names, seq.head_from_world)
    say(f"{name}: rendered {n} panoramas in {time.perf_counter() - t0:.0f} s")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PanokWarning)
        model, _ = pk.calibrate(seq.room.control.p_world, seq.room.control.q, seq.room.image_size)
    paths = [folder / nm for nm in seq.names]
    rows = []
    for label, truth_head, opts in RUNS:
        m = TrueHead(seq.room.head) if truth_head else model
        t0 = time.perf_counter()
        try:
            r = reconstruct(m, paths, work / f"out{seed}", progress=False, **opts)
        except ReconstructionError as e:
            rows.append({"sequence": name, "run": label, "failed": str(e)})
            continue
        seconds = time.perf_counter() - t0
        err = trajectory_errors(r.poses, seq.head_from_world)
        rows.append({"sequence": name, "run": label, "model": getattr(m, "name", "?"), "views": r.views,
                     "seconds_per_panorama": seconds / n, **r.stats, **err,
                     "poses_csv": poses_csv_text(r.names, r.poses)})
        say(f"  {label}: {err['registered']}/{n}, {r.stats['mean_reprojection_px']:.3f} px, centre "
            f"{1000 * (err['centre_rms_m'] or float('nan')):.3f} mm, rotation {err['rotation_rms_deg'] or float('nan'):.4f} deg, "
            f"scale {err['scale'] or float('nan'):.3f}, {seconds / n:.1f} s/pano")
    for r in rows:
        r["truth_csv"] = truth_csv
    return model.name, rows


def markdown(results, n, info):
    lines = ["# panok sfm on rendered panorama sequences", "",
             f"One run of benchmarks/sfm.py on {info['processor']} ({info['cores']} cores), pycolmap {info['pycolmap']} "
             f"on CPU, {n} panoramas 2048x1024 per sequence, sequential matching, 8192 SIFT features per panorama, "
             "every mode at its defaults otherwise.", "",
             "Errors against the true head poses after the Sim(3) that best maps the estimated head centres onto the "
             "true ones (panok_cv.poses.trajectory_errors): head-centre RMS; relative rotation RMS over all pairs "
             "(world-frame R_i^T R_j); the Sim(3) scale (1.000 = metric); the head-centre RMS once the head "
             "origin's lever arm (a constant offset in the head, which one calibration room fixes only to its "
             "cameras' mean centre error) is fitted too, and that lever arm.", "",
             "## Summary: panok's defaults against the true head (the floor) and COLMAP's recipe", "",
             "| sequence | head centre RMS (mm): panok / floor / recipe | relative rotation RMS (deg): panok / floor / recipe | "
             "panok vs floor (centre, rotation) | recipe vs panok (centre, rotation) | scale error | s / panorama |",
             "|---|---|---|---|---|---|---|"]
    for name, _, rows in results:
        by = {r["run"]: r for r in rows if "failed" not in r}
        ours, floor, recipe = (by.get(RUNS[0][0]), by.get(RUNS[-1][0]), by.get(RUNS[3][0]))
        if not (ours and floor and recipe):
            lines.append(f"| {name} | a run failed (below) ||||||")
            continue
        c, r_ = "centre_rms_m", "rotation_rms_deg"
        lines.append(f"| {name} | {1000 * ours[c]:.3f} / {1000 * floor[c]:.3f} / {1000 * recipe[c]:.3f} | "
                     f"{ours[r_]:.4f} / {floor[r_]:.4f} / {recipe[r_]:.4f} | {ours[c] / floor[c]:.1f}x, {ours[r_] / floor[r_]:.2f}x | "
                     f"{recipe[c] / ours[c]:.1f}x, {recipe[r_] / ours[r_]:.0f}x | {100 * abs(ours['scale'] - 1):.1f} % | "
                     f"{ours['seconds_per_panorama']:.1f} |")
    lines.append("")
    for name, model_name, rows in results:
        lines += [f"## {name} (calibrated model: {model_name})", "",
                  "| run | registered | reprojection (px) | head centre RMS (mm) | relative rotation RMS (deg) | scale | "
                  "centre RMS without lever arm (mm) | lever arm (mm) | points | s / panorama |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if "failed" in r:
                lines.append(f"| {r['run']} | failed: {r['failed']} |||||||||")
                continue
            f = lambda v, k=1000.0, d=3: "n/a" if v is None else f"{k * v:.{d}f}"
            lines.append(f"| {r['run']} | {r['registered']}/{r['panoramas']} | {r['mean_reprojection_px']:.3f} | "
                         f"{f(r['centre_rms_m'])} | {f(r['rotation_rms_deg'], 1.0, 4)} | {f(r['scale'], 1.0, 3)} | "
                         f"{f(r['centre_rms_lever_m'])} | {f(r['lever_arm_m'], 1000.0, 2)} | {r['points']} | "
                         f"{r['seconds_per_panorama']:.1f} |")
        lines.append("")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--panoramas", type=int, default=8)
    ap.add_argument("--output", default=str(HERE / "SFM.md"))
    ap.add_argument("--markdown-only", action="store_true", help="rewrite SFM.md from SFM.json, run nothing")
    a = ap.parse_args()
    if a.markdown_only:
        saved = json.loads(Path(a.output).with_suffix(".json").read_text(encoding="utf-8"))
        Path(a.output).write_text(markdown(saved["results"], a.panoramas, saved["machine"]), encoding="utf-8")
        return
    say = lambda m: print(m, file=sys.stderr, flush=True)
    import os
    import pycolmap
    info = {"processor": processor(), "cores": os.cpu_count(), "pycolmap": pycolmap.__version__}
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, seed, kwargs in SEQUENCES:
            model_name, rows = run_sequence(name, seed, kwargs, a.panoramas, Path(tmp), say)
            results.append((name, model_name, rows))
    Path(a.output).write_text(markdown(results, a.panoramas, info), encoding="utf-8")
    Path(a.output).with_suffix(".json").write_text(json.dumps({"machine": info, "results": results}, indent=1),
                                                   encoding="utf-8")
    say(f"wrote {a.output}")


if __name__ == "__main__":
    main()

"""The demo report: DIR/report.md with the paper's six tables (both systems) and its figures (PNG).

Only formats what :func:`panok_cv.pipeline.run_paper_pipeline` returned; every number in the report is
one of those, written with ``fmt``.
"""
from pathlib import Path

import numpy as np

from .io import atomic_write_text

PAPER = {"affine3d_improvement_pct": 88.40, "dlt_residual_improvement_pct": 84.6,
         "principal_point_pct": 109.0, "L_difference": 0.4486}


def fmt(x, digits=4):
    """The one number format of the report."""
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not np.isfinite(x):
        return "n/a"
    if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-3):
        return f"{x:.{digits}e}"
    return f"{x:.{digits}f}"


def _table(title, header, rows):
    out = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def tables(res):
    c, k = res.conventional, res.kmeans
    t = []
    t.append(_table("Table 1. SVD results of the elliptic coordinate system", ["", "conventional", "K-Means"],
                    [[f"singular value {i + 1}", fmt(c.svd_singular_values[i]), fmt(k.svd_singular_values[i])]
                     for i in range(3)] +
                    [[f"paraboloid {n}", fmt(c.paraboloid[n]), fmt(k.paraboloid[n])] for n in ("a", "b", "c", "rmse")]))
    t.append(_table("Table 2. RMSE of the 3-D affine transformation (m)", ["axis", "conventional", "K-Means"],
                    [[ax, fmt(c.affine3d_rmse_axis[i]), fmt(k.affine3d_rmse_axis[i])] for i, ax in enumerate("XYZ")] +
                    [["total", fmt(c.affine3d_rmse), fmt(k.affine3d_rmse)]]))
    t.append(_table("Table 3. DLT parameters (image coordinates in mm)", ["parameter", "conventional", "K-Means"],
                    [[f"L{i + 1}", fmt(c.dlt_L[i], 6), fmt(k.dlt_L[i], 6)] for i in range(11)] +
                    [["residual RMS (mm)", fmt(c.dlt_rms_mm), fmt(k.dlt_rms_mm)]]))
    t.append(_table("Table 4. RMSE of the DLT parameters", ["parameter", "conventional", "K-Means"],
                    [[f"L{i + 1}", fmt(c.dlt_parameter_rmse[i], 6), fmt(k.dlt_parameter_rmse[i], 6)] for i in range(11)]))
    t.append(_table("Table 5. IOP via DLT (mm)", ["", "conventional", "K-Means"],
                    [[n, fmt(c.iop[n]), fmt(k.iop[n])] for n in ("x0", "y0", "cx", "cy", "L")]))
    t.append(_table("Table 6. EOP via DLT (m, rad)", ["", "conventional", "K-Means"],
                    [[n, fmt(c.eop[n]), fmt(k.eop[n])] for n in ("X0", "Y0", "Z0", "omega", "phi", "kappa")]))
    return t


def claims_section(res):
    cl = res.claims
    agree = lambda ours, paper, tol: "agrees" if abs(ours - paper) <= tol else "does not agree"
    lines = ["## Against the paper's claims", "",
             "| claim | paper | ours | verdict |", "|---|---|---|---|",
             f"| 3-D affine residuals, K-Means vs conventional (Table 2) | {PAPER['affine3d_improvement_pct']} % better | "
             f"{fmt(cl['affine3d_improvement_pct'], 1)} % better | {agree(cl['affine3d_improvement_pct'], 88.40, 10)} |",
             f"| DLT residuals (Table 3) | {PAPER['dlt_residual_improvement_pct']} % better | "
             f"{fmt(cl['dlt_residual_improvement_pct'], 1)} % better | {agree(cl['dlt_residual_improvement_pct'], 84.6, 10)} |",
             f"| principal point offset (Table 5) | 109 % advantage, 'approaches zero' | offset {fmt(cl['principal_point_conv_mm'])} -> "
             f"{fmt(cl['principal_point_kmeans_mm'])} mm: {fmt(cl['principal_point_reduction_pct'], 1)} % smaller "
             f"({fmt(cl['principal_point_change_rel_kmeans_pct'], 1)} % of the K-Means value) | "
             f"{'agrees' if cl['principal_point_reduction_pct'] > 90 else 'does not agree'} |",
             f"| difference in L (Table 5) | 0.4486 | {fmt(cl['L_difference'], 6)} | {agree(cl['L_difference'], 0.4486, 0.05)} |",
             "",
             "Plainly: the K-Means system's rays do explain the room better than the conventional rays (Table 2), "
             "but by less than the paper reports. A DLT is a perspective projection: fitted to a 360-degree "
             "panorama it leaves residuals of millimetres on the image whichever image coordinate system it is "
             "given, because a correction of a few pixels cannot make a panorama perspective. So the DLT-based "
             "claims (Tables 3-6) do not reproduce here. What does remove the error is modelling its cause: "
             "the non-central rig (below).", ""]
    if res.models:
        lines += ["### Held-out check points, every registered model", "",
                  "Check points were never used in a fit; errors are against their noise-free positions "
                  "(RMS of the Euclidean pixel error; mm on the panorama sphere at 0.00465 mm a pixel).", "",
                  "| model | parameters | train RMS (px) | 5-fold CV RMS (px) | held-out RMS (px) | held-out RMS (mm) |",
                  "|---|---|---|---|---|---|"]
        for n, m in sorted(res.models.items(), key=lambda kv: kv[1]["heldout_rms_px"]):
            lines.append(f"| {n} | {m['n_parameters']} | {fmt(m['train_rms_px'], 3)} | {fmt(m['cv_rms_px'], 3)} | "
                         f"{fmt(m['heldout_rms_px'], 3)} | {fmt(m['heldout_rms_mm'], 5)} |")
        if "equirect" in res.models and "kmeans-grid" in res.models:
            e, k = res.models["equirect"]["heldout_rms_px"], res.models["kmeans-grid"]["heldout_rms_px"]
            lines += ["", f"kmeans-grid vs equirect on the check points: {fmt(k, 3)} vs {fmt(e, 3)} px "
                          f"({fmt(100 * (1 - k / e), 1)} % lower)."]
        lines.append("")
    return "\n".join(lines)


def write_report(res, folder, progress=None, extra_sections=()):
    """Write report.md and the figures into ``folder``; returns the list of files written."""
    from . import report_figures
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    figs = report_figures.all_figures(res, folder, progress)
    seg = res.segmentation
    text = ["# panok_cv demo: the K-Means non-uniform image coordinate system on the bundled Ladybug2 room", "",
            f"{res.n_control} control points, panorama {res.image_size[0]}x{res.image_size[1]}, "
            f"K-Means k = {seg['k']} ({seg['distance']}), SSE {fmt(seg['sse'])} (lowest of "
            f"{len(seg['replicate_sse'])} replicates), focal half-distance {fmt(seg['focal_half_distance_m'], 3)} m.",
            "", "Conventional system: measured pixels in centred photogrammetric coordinates (mm) and central "
            "equirectangular rays. K-Means system: the `kmeans-grid` model's non-uniform coordinates and rays "
            f"(2-D affine conventional -> non-uniform: RMS {fmt(res.affine2d_rmse_mm, 5)} mm).", "",
            "## Tables", ""]
    text += tables(res)
    text.append(claims_section(res))
    text += list(extra_sections)
    text += ["## Figures", ""] + [f"![{title}]({name})\n\n*{title}*\n" for name, title in figs]
    atomic_write_text(folder / "report.md", "\n".join(text))
    return ["report.md"] + [n for n, _ in figs]

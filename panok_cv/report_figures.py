"""The demo report's figures (like the paper's Figs. 6-15), one function each."""
import numpy as np

from . import geometry as g
from .plots import plt, save, pano_axes


def fig6_surface(res, path):
    fig = plt.figure(figsize=(11, 4.5))
    for i, (sysr, ell, title) in enumerate(((res.conventional, res.elliptic_pixels, "conventional (from pixels)"),
                                            (res.kmeans, res.elliptic_points, "K-Means (3-D head-frame points)"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        c = (ell - ell.mean(axis=0)) @ sysr.svd_axes.T
        ax.scatter(c[:, 0], c[:, 1], c[:, 2], s=8, c=c[:, 2], cmap="viridis")
        pb = sysr.paraboloid
        if np.isfinite(pb["a"]) and np.isfinite(pb["b"]):
            xx, yy = np.meshgrid(np.linspace(c[:, 0].min(), c[:, 0].max(), 20), np.linspace(c[:, 1].min(), c[:, 1].max(), 20))
            ax.plot_wireframe(xx, yy, pb["c"] * (xx ** 2 / pb["a"] ** 2 - yy ** 2 / pb["b"] ** 2), color="0.6", lw=0.4)
        ax.set_title(f"elliptic coordinates in the SVD frame: {title}", fontsize=9)
    save(fig, path)


def fig7_depth(res, path):
    fig, ax = pano_axes(res.image_size, "Fig. 7: depth field (distance from the head, m), linear interpolation")
    w, h = res.image_size
    im = ax.imshow(res.depth_grid, extent=(-0.5, w - 0.5, h - 0.5, -0.5), cmap="viridis")
    ax.scatter(res.control_px[:, 0], res.control_px[:, 1], c=res.control_depth, cmap="viridis", edgecolors="k", s=20)
    fig.colorbar(im, ax=ax, label="depth (m)", shrink=0.7)
    save(fig, path)


def fig8_clusters(res, path):
    fig, ax = pano_axes(res.image_size, f"Fig. 8: K-Means clusters (k = {res.segmentation['k']}) and centres")
    labels = np.array(res.segmentation["labels"])
    ax.scatter(res.control_px[:, 0], res.control_px[:, 1], c=labels, cmap="tab20", s=18)
    ax.scatter(res.nodes_px[:, 0], res.nodes_px[:, 1], marker="X", s=120, c=np.arange(len(res.nodes_px)),
               cmap="tab20", edgecolors="k")
    for j, (u, v) in enumerate(res.nodes_px):
        ax.annotate(f"CP{j + 1}", (u, v), textcoords="offset points", xytext=(5, 5), fontsize=8)
    save(fig, path)


def fig9_grid(res, path):
    fig, ax = pano_axes(res.image_size, "Fig. 9: non-uniform grid nodes (cluster centres with depth) and grid lines")
    for u, v in res.nodes_px:
        ax.axvline(u, color="0.5", lw=0.7)
        ax.axhline(v, color="0.5", lw=0.7)
    sc = ax.scatter(res.nodes_px[:, 0], res.nodes_px[:, 1], c=res.node_depth, cmap="viridis", s=80, edgecolors="k")
    fig.colorbar(sc, ax=ax, label="node depth (m)", shrink=0.7)
    save(fig, path)


def fig10_grid_over_pano(res, path):
    km = res.kmeans_model
    w, h = res.image_size
    fig, ax = pano_axes(res.image_size, "Fig. 10: the non-uniform coordinate system over the panorama "
                                         "(correction at 3 m, arrows x20)")
    ax.imshow(res.depth_grid, extent=(-0.5, w - 0.5, h - 0.5, -0.5), cmap="gray", alpha=0.6)
    gu, gv = np.meshgrid(np.linspace(16, w - 16, 48), np.linspace(16, h - 16, 24))
    q = np.column_stack([gu.ravel(), gv.ravel()])
    ideal = km.undistortPoints(q, depth=3.0).reshape(-1, 2)
    d = ideal - q
    d[:, 0] = g.wrap_du(d[:, 0], w)
    ax.quiver(q[:, 0], q[:, 1], d[:, 0], -d[:, 1], np.hypot(d[:, 0], d[:, 1]), angles="xy", scale_units="xy",
              scale=1 / 20, cmap="plasma", width=0.002)
    for u, v in res.nodes_px:
        ax.axvline(u, color="c", lw=0.5)
        ax.axhline(v, color="c", lw=0.5)
    save(fig, path)


def fig12_affine(res, path):
    fig, axes = plt.subplots(3, 1, figsize=(10, 6), sharex=True)
    n = np.arange(res.n_control)
    for i, ax in enumerate(axes):
        ax.bar(n - 0.2, res.conventional.affine3d_residuals[:, i] * 1000, 0.4, label="conventional")
        ax.bar(n + 0.2, res.kmeans.affine3d_residuals[:, i] * 1000, 0.4, label="K-Means")
        ax.set_ylabel(f"d{'XYZ'[i]} (mm)")
    axes[0].legend(fontsize=8)
    axes[0].set_title("Fig. 12: residuals of the 3-D affine transformation, control points")
    axes[-1].set_xlabel("control point")
    save(fig, path)


def fig13_dlt(res, path):
    fig, ax = plt.subplots(figsize=(10, 4))
    n = np.arange(res.n_control)
    for sysr in (res.conventional, res.kmeans):
        ax.plot(n, np.hypot(*sysr.dlt_residuals_mm.T), ".-", lw=0.6, label=f"{sysr.name} (RMS {sysr.dlt_rms_mm:.3f} mm)")
    ax.set_xlabel("control point")
    ax.set_ylabel("DLT residual (mm)")
    ax.set_title("Fig. 13: DLT residuals, conventional and K-Means image coordinate systems")
    ax.legend(fontsize=8)
    save(fig, path)


def fig14_image_residuals(res, path):
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, sysr in zip(axes, (res.conventional, res.kmeans)):
        xy, r = sysr.image_xy_mm, sysr.dlt_residuals_mm
        ax.quiver(xy[:, 0], xy[:, 1], r[:, 0], r[:, 1], np.hypot(r[:, 0], r[:, 1]), angles="xy", cmap="viridis")
        ax.set_title(f"Fig. 14: image residuals via DLT, {sysr.name}", fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
    save(fig, path)


def fig15_dlt_rmse(res, path):
    fig, ax = plt.subplots(figsize=(9, 4))
    i = np.arange(11)
    ax.bar(i - 0.2, res.conventional.dlt_parameter_rmse, 0.4, label="conventional")
    ax.bar(i + 0.2, res.kmeans.dlt_parameter_rmse, 0.4, label="K-Means")
    ax.set_yscale("log")
    ax.set_xticks(i, [f"L{k + 1}" for k in i])
    ax.set_ylabel("RMSE")
    ax.set_title("Fig. 15: RMSE of the DLT parameters")
    ax.legend(fontsize=8)
    save(fig, path)


def fig_models(res, path):
    names = sorted(res.models, key=lambda n: res.models[n]["heldout_rms_px"])
    vals = [res.models[n]["heldout_rms_px"] for n in names]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.barh(names, vals, color="C0")
    ax.set_xscale("log")
    ax.set_xlabel("held-out RMS (px, log scale)")
    ax.set_title("Held-out check-point error of every registered model")
    for y, v in enumerate(vals):
        ax.text(v, y, f" {v:.2f}", va="center", fontsize=8)
    save(fig, path)


FIGURES = (
    ("fig06_projection_surface.png", "Fig. 6: elliptic projection surface (SVD frame, hyperbolic paraboloid)", fig6_surface),
    ("fig07_depth_field.png", "Fig. 7: depth field", fig7_depth),
    ("fig08_kmeans_clusters.png", "Fig. 8: K-Means clusters and centres", fig8_clusters),
    ("fig09_grid_nodes_lines.png", "Fig. 9: non-uniform grid nodes and lines", fig9_grid),
    ("fig10_grid_over_panorama.png", "Fig. 10: the grid over the panorama", fig10_grid_over_pano),
    ("fig12_affine_residuals.png", "Fig. 12: residuals of 3-D coordinates", fig12_affine),
    ("fig13_dlt_residuals.png", "Fig. 13: DLT residuals", fig13_dlt),
    ("fig14_image_residuals.png", "Fig. 14: image coordinate residuals", fig14_image_residuals),
    ("fig15_dlt_parameter_rmse.png", "Fig. 15: RMSE of DLT parameters", fig15_dlt_rmse),
)


def all_figures(res, folder, progress=None):
    done = []
    figs = list(FIGURES) + ([("fig_models_heldout.png", "Held-out error of every model", fig_models)] if res.models else [])
    for k, (name, title, fn) in enumerate(figs):
        if progress:
            progress(f"figure {k + 1}/{len(figs)}: {name}")
        fn(res, folder / name)
        done.append((name, title))
    return done

"""Figures (matplotlib, Agg backend: no display needed). Each function writes one PNG atomically."""
import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .io import atomic_write_bytes  # noqa: E402


def save(fig, path):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def pano_axes(image_size, title):
    fig, ax = plt.subplots(figsize=(10, 5.4))
    w, h = image_size
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(title)
    return fig, ax


def residual_plot(q, residuals, image_size, path, title, scale=None):
    """Residual vectors (N, 2) at pixels q (N, 2), coloured by length."""
    fig, ax = pano_axes(image_size, title)
    err = np.hypot(residuals[:, 0], residuals[:, 1])
    scale = scale or max(np.percentile(err, 90), 1e-9) / 40.0
    quiv = ax.quiver(q[:, 0], q[:, 1], residuals[:, 0], -residuals[:, 1], err, angles="xy", scale_units="xy",
                     scale=scale, cmap="viridis", width=0.002)
    fig.colorbar(quiv, ax=ax, label="error (px)", shrink=0.7)
    ax.text(0.01, 0.01, f"arrows x{1 / scale:.0f}", transform=ax.transAxes, fontsize=8)
    save(fig, path)


def colour_norm(values, percentiles=(1, 99)):
    """A logarithmic colour scale from the 1st to the 99th percentile of the positive finite values."""
    finite = values[np.isfinite(values) & (values > 0)]
    lo, hi = np.percentile(finite, percentiles) if finite.size else (1e-3, 1.0)
    lo = max(float(lo), 1e-6)
    return matplotlib.colors.LogNorm(vmin=lo, vmax=max(float(hi), 1.01 * lo), clip=True)


def scalar_map(values, image_size, path, title, label, points=None, log=False):
    """A scalar over the panorama. log: a logarithmic colour scale from the 1st to the 99th percentile
    (an uncertainty map spans decades: its few huge values at the poles would blacken a linear one)."""
    fig, ax = pano_axes(image_size, title)
    w, h = image_size
    im = ax.imshow(values, extent=(-0.5, w - 0.5, h - 0.5, -0.5), cmap="magma", interpolation="bilinear",
                   norm=colour_norm(values) if log else None)
    fig.colorbar(im, ax=ax, label=label, shrink=0.7)
    if points is not None:
        ax.plot(points[:, 0], points[:, 1], "c.", ms=3)
    save(fig, path)


def seam_map(model, path, title, points=None, errors=None, step=4):
    """The model's camera regions over the panorama (one colour a camera, the seams where they meet), its
    cameras' names at their regions, and optionally points coloured by their error."""
    w, h = model.image_size
    u, v = np.meshgrid(np.arange(0, w, step, dtype=float), np.arange(0, h, step, dtype=float))
    cams = model.camera_of_pixel(np.column_stack([u.ravel(), v.ravel()])).reshape(u.shape)
    fig, ax = pano_axes(model.image_size, title)
    n = int(cams.max()) + 1
    ax.imshow(cams, extent=(-0.5, w - 0.5, h - 0.5, -0.5), cmap="tab10", vmin=0, vmax=9, interpolation="nearest",
              alpha=0.45)
    ax.contour(u, v, cams, levels=np.arange(n) + 0.5, colors="k", linewidths=0.8)
    for i in range(n):
        m = cams == i
        if m.any():
            ax.text(float(np.median(u[m])), float(np.median(v[m])), str(i), ha="center", va="center", fontsize=11,
                    weight="bold")
    if points is not None and len(points):
        sc = ax.scatter(points[:, 0], points[:, 1], c=errors, s=9, cmap="viridis", edgecolors="none")
        fig.colorbar(sc, ax=ax, label="error (px)", shrink=0.7)
    save(fig, path)


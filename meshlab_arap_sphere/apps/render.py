"""Headless pictures of a spherical map (matplotlib, Agg canvas: no display, no GPU).

* :func:`render_map` (``arap-sphere render INPUT SPHERE -o FIGURE.png``): the
  model and its sphere side by side from the same viewpoint, faces coloured by
  their rigidity distortion ``(s1 - 1)^2 + (s2 - 1)^2`` on one shared colour
  scale, with a colour bar and the three measures (D_rigidity, D_angle,
  D_area) in the title.
* :func:`write_plots`: the energy curve per iteration (the paper's Fig. 7) and
  a histogram of the per-face distortion (``run --plots``).

Drawing is a painter's algorithm on a 2-D ``PolyCollection`` (orthographic
view, back faces culled, Lambert shading), which is much faster than
``mplot3d``.  Meshes with more than ``max_faces`` faces are drawn from a copy
decimated with ``fast_simplification``; each kept face takes the value of the
nearest original face centroid, so a 500k-vertex mesh renders in seconds.

matplotlib is optional (extra ``plots``); :class:`MissingDependencyError`
explains how to install it.  Heavy imports happen inside the functions.
"""
from __future__ import annotations

import os

from ..errors import MeshInputError, MissingDependencyError

__all__ = ["render_map", "render_panels", "write_plots", "decimate_for_display",
           "load_mesh_and_sphere", "require_matplotlib"]

#: faces drawn per panel before decimation kicks in.
DEFAULT_MAX_FACES = 30000
DEFAULT_SIZE = (1600, 800)
#: default viewing direction (azimuth about +y, elevation), degrees; y is up.
DEFAULT_VIEW = (-30.0, 20.0)


def require_matplotlib():
    """(matplotlib, Figure, FigureCanvasAgg); MissingDependencyError when it is not installed."""
    try:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise MissingDependencyError(
            "pictures need matplotlib: pip install 'meshlab-arap-sphere[plots]' "
            "(or pip install matplotlib)") from None
    return matplotlib, Figure, FigureCanvasAgg


def _save_figure(fig, canvas, path, dpi):
    """Save a figure atomically as PNG (temporary file + os.replace)."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise MeshInputError(f"{path}: output directory {directory} does not exist")
    from ..mesh.io import atomic_output

    with atomic_output(path, suffix=".png") as tmp:
        canvas.print_png(tmp) if dpi is None else fig.savefig(tmp, dpi=dpi, format="png")


# --------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------
def decimate_for_display(V, F, values, max_faces=DEFAULT_MAX_FACES):
    """Decimate a mesh for drawing and carry per-face values over.

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int
    values : (m,) float64 or None
        Per-face values of the full mesh.
    max_faces : int
        Keep at most about this many faces.

    Returns
    -------
    V2 : (n', 3) float64; F2 : (m', 3) int64
    values2 : (m',) float64 or None
        Value of the nearest original face centroid of each kept face.
    """
    import numpy as np

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) <= max_faces:
        return V, F, values
    import fast_simplification
    from scipy.spatial import cKDTree

    V2, F2 = fast_simplification.simplify(V, F, target_reduction=1.0 - max_faces / len(F))
    F2 = np.asarray(F2, dtype=np.int64)
    if values is None:
        return V2, F2, None
    _, nearest = cKDTree(V[F].mean(axis=1)).query(V2[F2].mean(axis=1))
    return V2, F2, np.asarray(values)[nearest]


def _view_basis(view):
    """Orthonormal (right, up, towards-camera) rows for (azimuth, elevation) in degrees, y up."""
    import numpy as np

    az, el = np.radians(view[0]), np.radians(view[1])
    toward = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
    right = np.cross([0.0, 1.0, 0.0], toward)
    right /= np.linalg.norm(right)
    up = np.cross(toward, right)
    return np.stack([right, up, toward])


def _draw_mesh(ax, V, F, colors, view, *, edge_color=None, linewidth=0.0):
    """Draw one mesh into a 2-D axes: cull, sort back to front, shade.

    Parameters
    ----------
    ax : matplotlib Axes
    V : (n, 3) float64; F : (m, 3) int64
    colors : (m, 4) float64 RGBA in [0, 1]
    view : (azimuth, elevation) degrees
    """
    import numpy as np
    from matplotlib.collections import PolyCollection

    basis = _view_basis(view)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    P = (V - centre) @ basis.T                             # x right, y up, z toward camera
    tri = P[F]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    facing = normal[:, 2] > 0
    keep = np.flatnonzero(facing)
    order = keep[np.argsort(tri[keep, :, 2].mean(axis=1), kind="stable")]
    light = np.abs(normal[order, 2]) / np.maximum(length[order], 1e-300)
    shade = (0.35 + 0.65 * light)[:, None]
    rgba = colors[order].copy()
    rgba[:, :3] *= shade
    collection = PolyCollection(tri[order, :, :2], facecolors=rgba,
                                edgecolors=rgba if edge_color is None else edge_color,
                                linewidths=linewidth if edge_color is not None else 0.25,
                                antialiaseds=edge_color is not None)
    ax.add_collection(collection)
    # frame the projected outline itself (the 3-D box centre projects off its centre)
    low, high = P[:, :2].min(axis=0), P[:, :2].max(axis=0)
    mid, half = 0.5 * (low + high), 0.5 * (high - low).max() * 1.1
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_aspect("equal")
    ax.set_axis_off()


def render_panels(path, panels, *, size=DEFAULT_SIZE, title=None, colorbar=None, view=DEFAULT_VIEW,
                  max_faces=DEFAULT_MAX_FACES):
    """Draw meshes side by side into a PNG of exactly ``size`` pixels.

    Parameters
    ----------
    path : str
        Output .png (written atomically).
    panels : list of dict
        Each ``{'V': (n, 3), 'F': (m, 3), 'values': (m,) or None,
        'color': RGB for value-less panels, 'label': str, 'edges': bool}``.
    size : (width, height) int pixels
    title : str, optional
    colorbar : dict, optional
        ``{'vmin', 'vmax', 'label', 'cmap'}``; the shared scale of every
        panel with values.
    view : (azimuth, elevation) degrees
    max_faces : int
        Panels with more faces are drawn from a decimated copy.
    """
    fig, canvas = panel_figure(panels, size=size, title=title, colorbar=colorbar, view=view,
                               max_faces=max_faces)
    _save_figure(fig, canvas, path, 100)
    return path


def _layout(size, n_panels, title, labels, colorbar):
    """Figure-fraction boxes of the title band, the panels and the colour bar.

    Sized in pixels from the font sizes, so that at any picture size the
    title, the panel labels, the meshes and the colour bar's numbers do not
    overlap or leave the picture.
    """
    width, height = size
    px = 100 / 72.0                                  # pixels per point at dpi 100
    margin = max(4.0, 0.012 * min(width, height))
    title_px = (10 * 1.45 * px + margin) if title else 0.0
    label_lines = max((label.count("\n") + 1 for label in labels if label), default=0)
    label_px = label_lines * 9 * 1.3 * px + (margin if label_lines else 0.0)
    cbar_px = (7 * px * 5.2 + 8 * px * 1.6 + 10 + 2 * margin) if colorbar else 0.0
    panel_top = height - title_px - label_px - margin
    panel_w = (width - cbar_px - margin * (n_panels + 1)) / n_panels
    boxes = [((margin + i * (panel_w + margin)) / width, margin / height,
              panel_w / width, (panel_top - margin) / height) for i in range(n_panels)]
    cbar = None
    if colorbar:
        bar_h = max(panel_top - 2 * margin - 12, 20.0)
        cbar = ((width - cbar_px + margin) / width, (margin + 6) / height, 10 / width, bar_h / height)
    return {"title_y": 1.0 - (margin / 2) / height, "panels": boxes, "colorbar": cbar}


def panel_figure(panels, *, size=DEFAULT_SIZE, title=None, colorbar=None, view=DEFAULT_VIEW,
                 max_faces=DEFAULT_MAX_FACES):
    """The figure of :func:`render_panels`, not saved: ``(Figure, FigureCanvasAgg)``."""
    import numpy as np

    matplotlib, Figure, FigureCanvasAgg = require_matplotlib()
    width, height = int(size[0]), int(size[1])
    if width < 50 or height < 50:
        raise ValueError(f"figure size must be at least 50x50 pixels, got {width}x{height}")
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    colorbar = colorbar or {}
    cmap = matplotlib.colormaps[colorbar.get("cmap", "viridis")]
    norm = matplotlib.colors.Normalize(colorbar.get("vmin", 0.0), colorbar.get("vmax", 1.0))
    drawn, labels = [], []
    for panel in panels:
        V, F, values = decimate_for_display(panel["V"], panel["F"], panel.get("values"), max_faces)
        label = panel.get("label", "")
        if len(F) < len(panel["F"]):
            label += f"\n(drawn decimated: {len(F)} of {len(panel['F'])} faces)"
        drawn.append((V, F, values, panel))
        labels.append(label)
    layout = _layout((width, height), len(panels), title, labels, colorbar)
    for (V, F, values, panel), label, box in zip(drawn, labels, layout["panels"]):
        if values is not None:
            colors = cmap(norm(np.where(np.isfinite(values), values, norm.vmin)))
        else:
            colors = np.tile(np.r_[matplotlib.colors.to_rgb(panel.get("color", "0.8")), 1.0], (len(F), 1))
        ax = fig.add_axes(box)
        edges = "0.15" if panel.get("edges") else None
        _draw_mesh(ax, V, F, colors, view, edge_color=edges, linewidth=0.15 if edges else 0.0)
        if label:
            ax.set_title(label, fontsize=9, pad=2)
    fitted = [(ax.title, box[2] * width) for ax, box in zip(fig.axes, layout["panels"])
              if ax.get_title()]
    if colorbar:
        cax = fig.add_axes(layout["colorbar"])
        mappable = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
        cb = fig.colorbar(mappable, cax=cax, extend="max" if colorbar.get("clipped") else "neither")
        cb.set_label(colorbar.get("label", ""), fontsize=8)
        cb.ax.tick_params(labelsize=7)
        fitted.append((cb.ax.yaxis.label, layout["colorbar"][3] * height))
    if title:
        fitted.append((fig.suptitle(title, fontsize=10, y=layout["title_y"], va="top"),
                       width - 8.0))
    _fit_texts(canvas, fitted)
    return fig, canvas


def _fit_texts(canvas, texts, smallest=5.0):
    """Shrink each text until its long side fits its room (pixels); a text too long even at
    ``smallest`` points is cut short with an ellipsis."""
    renderer = canvas.get_renderer()
    for text, room in texts:
        for _ in range(4):
            box = text.get_window_extent(renderer)
            extent = max(box.width, box.height)
            if extent <= room:
                break
            size = text.get_fontsize() * room / extent * 0.97
            if size < smallest:
                keep = max(int(len(text.get_text()) * room / extent) - 1, 1)
                text.set_text(text.get_text()[:keep] + "…")
                size = smallest
            text.set_fontsize(size)


def colour_scale(values):
    """Shared colour range: 0 .. 98th percentile of the finite values."""
    import numpy as np

    finite = values[np.isfinite(values)]
    vmax = float(np.quantile(finite, 0.98)) if len(finite) else 1.0
    if not vmax > 0:
        vmax = float(finite.max()) if len(finite) and finite.max() > 0 else 1.0
    return {"vmin": 0.0, "vmax": vmax, "clipped": bool(len(finite) and finite.max() > vmax),
            "label": "rigidity (s1-1)^2+(s2-1)^2", "cmap": "viridis"}


def display_rotation(V, U):
    """Rotation that best aligns the sphere with the model (orthogonal Procrustes).

    Parameters
    ----------
    V : (n, 3) float64 model; U : (n, 3) float64 sphere map.

    Returns
    -------
    (3, 3) float64
        Proper rotation ``R`` minimising ``sum |R u_i - (v_i - mean v)|^2``;
        used for drawing only (distortion is rotation invariant).
    """
    import numpy as np

    H = U.T @ (V - V.mean(axis=0))
    W, _, Zt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Zt.T @ W.T))])
    return Zt.T @ D @ W.T


def measures_title(metrics, name=None):
    """``name: D_rigidity ..., D_angle ..., D_area ...`` from a metrics dict."""
    text = (f"D_rigidity {metrics['D_rigidity']:.4f}   D_angle {metrics['D_angle']:.3f}   "
            f"D_area {metrics['D_area']:.3f}")
    return f"{name}:   {text}" if name else text


def render_map(path, V, F, U, *, size=DEFAULT_SIZE, name=None, view=DEFAULT_VIEW,
               max_faces=DEFAULT_MAX_FACES, extra_panels=()):
    """Model and sphere side by side, coloured by per-face rigidity distortion.

    Parameters
    ----------
    path : str
        Output .png.
    V : (n, 3) float64
        Model positions.
    F : (m, 3) int
        Faces (shared by model and sphere).
    U : (n, 3) float64
        Sphere map.
    size : (width, height) pixels
    name : str, optional
        Shown in the title before the three measures.
    view : (azimuth, elevation) degrees, y up; the same for both panels.
    max_faces : int
        Decimate panels with more faces (values carried by nearest centroid).
    extra_panels : sequence of dict
        Appended panels (see :func:`render_panels`), e.g. a remeshed surface.

    Returns
    -------
    dict
        ``metrics`` (D_rigidity, D_angle, D_area ...) and ``path``.
    """
    import numpy as np

    from ..core.geometry.metrics import distortion_metrics, per_face_rigidity

    V = np.asarray(V, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    metrics = distortion_metrics(V, F, U)
    rigidity = per_face_rigidity(V, F, U)
    panels = [{"V": V, "F": F, "values": rigidity, "label": f"model ({len(V)} v)"},
              {"V": U @ display_rotation(V, U).T, "F": F, "values": rigidity,
               "label": "sphere map (rotated like the model)"}]
    panels.extend(extra_panels)
    render_panels(path, panels, size=size, title=measures_title(metrics, name),
                  colorbar=colour_scale(rigidity), view=view, max_faces=max_faces)
    return {"metrics": metrics, "path": path}


def energy_title(energy):
    """Title of the energy plot: ``energy`` holds the start and one value per iteration."""
    return f"energy per iteration ({max(len(energy) - 1, 0)} iterations)"


def write_plots(prefix, V, F, U, energy, *, size=(800, 500)):
    """Energy curve per iteration and histogram of per-face distortion.

    Parameters
    ----------
    prefix : str
        Files ``<prefix>.energy.png`` and ``<prefix>.distortion.png``.
    V : (n, 3) float64; F : (m, 3) int; U : (n, 3) float64
        Mesh and its sphere map.
    energy : sequence of float
        Paper energy per iteration (``SphereMap.history['energy']``, or the
        report's ``energy_history``).
    size : (width, height) pixels of each plot

    Returns
    -------
    list of str
        The two paths written.
    """
    import numpy as np

    from ..core.geometry.metrics import distortion_metrics, per_face_rigidity

    matplotlib, Figure, FigureCanvasAgg = require_matplotlib()
    dpi = 100
    paths = [f"{prefix}.energy.png", f"{prefix}.distortion.png"]
    energy = np.asarray(energy, dtype=np.float64)

    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if len(energy):
        ax.plot(np.arange(len(energy)), energy, "-o", ms=2.5, lw=1.2, color="C0")
        if np.all(energy > 0) and energy.max() / energy.min() > 20:
            ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("ARAP energy")
    ax.set_title(energy_title(energy), fontsize=10)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    _save_figure(fig, canvas, paths[0], dpi)

    rigidity = per_face_rigidity(V, F, U)
    finite = rigidity[np.isfinite(rigidity)]
    metrics = distortion_metrics(V, F, U)
    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    top = float(np.quantile(finite, 0.995)) if len(finite) else 1.0
    ax.hist(np.minimum(finite, top), bins=60, color="C2")
    ax.axvline(metrics["D_rigidity"], color="k", ls="--", lw=1,
               label=f"D_rigidity (area weighted) {metrics['D_rigidity']:.4f}")
    ax.set_xlabel("per-face rigidity distortion (s1-1)^2+(s2-1)^2 (top 0.5% clipped)")
    ax.set_ylabel("faces")
    ax.set_title(measures_title(metrics), fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save_figure(fig, canvas, paths[1], dpi)
    return paths


def load_mesh_and_sphere(input_path, sphere_path):
    """Load INPUT and SPHERE; clean INPUT only if it does not already match SPHERE.

    Returns
    -------
    V : (n, 3) float64; F : (m, 3) int64 (the sphere file's faces); U : (n, 3) float64

    Raises
    ------
    SphereMismatchError
        SPHERE is not a map of INPUT, or its vertices are not on a sphere
        centred at the origin (e.g. the model given as its own sphere).
    """
    import numpy as np

    from ..errors import SphereMismatchError
    from ..mesh.cleaning import clean_mesh
    from ..mesh.io import load_mesh, load_sphere_for

    V, F = load_mesh(input_path)
    try:
        U, F_s = load_sphere_for(V, F, sphere_path)
    except SphereMismatchError:
        V, F, _ = clean_mesh(V, F)
        U, F_s = load_sphere_for(V, F, sphere_path)
    radii = np.linalg.norm(U, axis=1)
    spread = float((radii.max() - radii.min()) / max(radii.mean(), 1e-300))
    if not spread <= 1e-5:
        raise SphereMismatchError(
            f"{os.path.basename(sphere_path)}: its vertices are not on a sphere centred at the "
            f"origin (radii {radii.min():.4g} to {radii.max():.4g}): give the sphere mesh that "
            "`arap-sphere run INPUT -o SPHERE` wrote")
    return V, np.asarray(F_s, dtype=np.int64), U

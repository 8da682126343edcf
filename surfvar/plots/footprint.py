"""The beam footprint on one surface: every field's beam outline, their union (the region the
maps cover), the surface's clear aperture and the circle that normalizes the error basis."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from .common import field_text, fmt, new_figure, save_png


def _aperture_patch(ap, **kw):
    """A matplotlib patch of one clear-aperture tuple (see :func:`beam_footprints`)."""
    from matplotlib.patches import Circle, Ellipse, Rectangle

    kind = ap[0]
    if kind == "circle":
        _, cx, cy, r = ap
        return Circle((cx, cy), r, **kw)
    if kind == "rectangle":
        _, cx, cy, hx, hy = ap
        return Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, **kw)
    if kind == "ellipse":
        _, cx, cy, hx, hy = ap
        return Ellipse((cx, cy), 2 * hx, 2 * hy, **kw)
    raise InputError(f"beam_footprints: clear aperture kind {kind!r} unknown (circle, rectangle or ellipse)")


def beam_footprints(x, y, field_of_ray, path, rim=None, pupil_angle=None, fields_xy=None, field_kind="angle",
                    clear_aperture=(), enclosing=None, grid=None, title: str = "") -> Path:
    """Every field's beam outline on a surface, with the clear aperture (local x, y, mm).

    Parameters
    ----------
    x, y, field_of_ray, rim, pupil_angle
        The ray hits on the surface and how to outline each field's beam, as for
        :func:`surfvar.footprint.beam_footprint_mask`.
    fields_xy : sequence of (x, y), optional
        The field points (system units), to name the extreme fields in the legend.
    field_kind : "angle" or "height"
    clear_aperture : sequence of tuples
        ``("circle", cx, cy, r)``, ``("rectangle", cx, cy, half_x, half_y)`` or
        ``("ellipse", cx, cy, half_x, half_y)`` in local mm: the surface's clear aperture,
        drawn as a thick black outline.
    enclosing : (cx, cy, r), optional
        The smallest circle enclosing every hit (the basis normalization), drawn dashed.
    grid : (X, Y, mask), optional
        The map grid and its footprint mask: the masked points are shaded (what the maps show).

    Returns
    -------
    Path
    """
    from matplotlib.collections import LineCollection

    from ..footprint import field_outline

    x = np.asarray(x, float).ravel()
    y = np.asarray(y, float).ravel()
    f = np.asarray(field_of_ray).ravel()
    if not (x.size == y.size == f.size) or x.size == 0:
        raise InputError("beam_footprints: x, y and field_of_ray must be non-empty and of one size")
    rim_a = None if rim is None else np.asarray(rim, bool).ravel()
    ang = None if pupil_angle is None else np.asarray(pupil_angle, float).ravel()
    ids = np.unique(f)
    fig = new_figure(7.6, 6.6)
    ax = fig.add_subplot(1, 1, 1)
    if grid is not None:
        X, Y, mask = grid
        from .common import grid_image

        grid_image(ax, X, Y, np.where(mask, 1.0, np.nan), cmap="Greys", vmin=0.0, vmax=6.0, zorder=0)
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    segs, colours = [], []
    chief = []
    for n, fi in enumerate(ids):
        sel = f == fi
        V = field_outline(x[sel], y[sel], None if rim_a is None else rim_a[sel], None if ang is None else ang[sel])
        if V.shape[0] >= 3:
            segs.append(np.vstack([V, V[:1]]))
            colours.append(cmap(n / max(len(ids) - 1, 1)))
        chief.append((x[sel][0], y[sel][0]))
    ax.add_collection(LineCollection(segs, colors=colours, linewidths=0.9, alpha=0.9, zorder=2))
    cx_, cy_ = np.array(chief).T
    ax.plot(cx_, cy_, ".", color="0.2", ms=3, zorder=3, label="first ray of each field (chief)")
    handles_extra = []
    from matplotlib.lines import Line2D

    if fields_xy is not None and len(fields_xy) == len(ids):
        for n in sorted({0, len(ids) - 1}):       # one entry when there is one field
            handles_extra.append(Line2D([], [], color=cmap(n / max(len(ids) - 1, 1)), lw=1.5,
                                        label=f"field {field_text(*fields_xy[n], field_kind)}"))
    handles_extra.insert(0, Line2D([], [], color=cmap(0.5), lw=1.5,
                                   label=(f"beam outline of each of {len(ids)} fields" if len(ids) != 1
                                          else "beam outline of the field")))
    pts = [np.column_stack([x, y])]
    for ap in clear_aperture or ():
        patch = _aperture_patch(ap, fill=False, ec="k", lw=1.8, zorder=4)
        ax.add_patch(patch)
        hx, hy = (ap[3], ap[3]) if ap[0] == "circle" else (ap[3], ap[4])
        pts.append(np.array([[ap[1] - hx, ap[2] - hy], [ap[1] + hx, ap[2] + hy]]))
    if clear_aperture:
        handles_extra.append(Line2D([], [], color="k", lw=1.8, label="clear aperture"))
    if enclosing is not None:
        from matplotlib.patches import Circle

        ecx, ecy, er = enclosing
        ax.add_patch(Circle((ecx, ecy), er, fill=False, ec="tab:red", lw=1.0, ls="--", zorder=4))
        pts.append(np.array([[ecx - er, ecy - er], [ecx + er, ecy + er]]))
        handles_extra.append(Line2D([], [], color="tab:red", lw=1.0, ls="--",
                                    label=f"enclosing circle (basis normalization), r = {fmt(er, 4)} mm"))
    if grid is not None:
        from matplotlib.patches import Patch

        handles_extra.append(Patch(color="0.85", label="map grid points on the footprint"))
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.05 * float(max(hi - lo))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm, surface local)")
    ax.set_ylabel("y (mm, surface local)")
    ax.grid(True, lw=0.3, alpha=0.5)
    h, lab = ax.get_legend_handles_labels()
    fig.legend(handles=handles_extra + h, loc="outside lower center", ncol=2, fontsize=7, frameon=False)
    span_x, span_y = float(np.ptp(x)), float(np.ptp(y))
    ax.set_title(f"{title or 'Beam footprint'}\nhits span {fmt(span_x, 4)} × {fmt(span_y, 4)} mm, "
                 f"{x.size // max(len(ids), 1)} rays per field", fontsize=9)
    return save_png(fig, path)


def surface_clear_aperture(surface) -> list:
    """The clear-aperture tuples of a surface for :func:`beam_footprints`: its hard apertures
    (obscurations left out), else its semi-diameter as a circle about the vertex."""
    out = []
    for ap in getattr(surface, "apertures", ()):
        if ap.obscuration:
            continue
        if ap.kind == "circular" and math.isfinite(ap.r_max):
            out.append(("circle", ap.dx, ap.dy, ap.r_max))
        elif ap.kind == "rectangular" and math.isfinite(ap.half_x) and math.isfinite(ap.half_y):
            out.append(("rectangle", ap.dx, ap.dy, ap.half_x, ap.half_y))
        elif ap.kind == "elliptical" and math.isfinite(ap.half_x) and math.isfinite(ap.half_y):
            out.append(("ellipse", ap.dx, ap.dy, ap.half_x, ap.half_y))
    sd = getattr(surface, "semi_diameter", None)
    if not out and sd and math.isfinite(sd) and sd > 0:
        out.append(("circle", 0.0, 0.0, float(sd)))
    return out

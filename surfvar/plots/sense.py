"""A small sketch of the analyzed surface's local frame: which way +z points, where the light comes
from, which side is material, and what a + and a − sag change do to it."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import new_figure, save_png


def surface_sense_sketch(sense: dict, path, title: str = "") -> Path:
    """Draw ``sense`` (summary.yaml ``surface_sense``, :func:`surfvar.analysis.readout.surface_sense`).

    A section through the surface in its local frame (x across, z up, as the maps' sag is
    measured): the surface, its material side hatched (a mirror's substrate; a lens's glass), the
    incoming light as arrows, and the surface moved by a + and a − sag change (dashed), each
    labelled with what it means as material — the same words as the maps' colour bars.

    Returns
    -------
    Path
    """
    from matplotlib.patches import FancyArrowPatch, Polygon

    fig = new_figure(5.6, 3.9)
    ax = fig.add_subplot(1, 1, 1)
    x = np.linspace(-1.0, 1.0, 101)
    z0 = 0.12 * x * x
    forward = sense.get("light_travels", "+z") == "+z"
    plus_side = sense.get("medium_plus_z", "")
    minus_side = sense.get("medium_minus_z", "")
    top, bottom = 1.05, -1.05
    # the material side: the +z side when its medium is the substrate or a glass (not air)
    def filled(name: str) -> bool:
        return bool(name) and name != "air"

    for side_name, above in ((plus_side, True), (minus_side, False)):
        if not filled(side_name):
            continue
        edge = top if above else bottom
        poly = np.vstack([np.column_stack([x, z0]), [[1.0, edge], [-1.0, edge]]])
        ax.add_patch(Polygon(poly, closed=True, facecolor="0.88", edgecolor="none", hatch="///", zorder=1))
        ax.text(-0.6, 0.78 if above else -0.8, side_name, ha="center", va="center", fontsize=9, zorder=5,
                bbox=dict(boxstyle="round", fc="white", ec="0.7"))
    ax.plot(x, z0, color="k", lw=2.0, zorder=3, label="nominal surface")
    d = 0.22
    ax.plot(x, z0 + d, color="tab:red", lw=1.3, ls="--", zorder=3)
    ax.plot(x, z0 - d, color="tab:blue", lw=1.3, ls="--", zorder=3)
    ax.text(-1.0, 0.12 + d + 0.05, f"+ sag (toward the upper map): {sense.get('positive_sag', '').split(' (')[0]}",
            color="tab:red", fontsize=8, ha="left", va="bottom", zorder=5,
            bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.9))
    ax.text(-1.0, 0.12 - d - 0.05, f"− sag (toward the lower map): {sense.get('negative_sag', '').split(' (')[0]}",
            color="tab:blue", fontsize=8, ha="left", va="top", zorder=5,
            bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.9))
    # the local frame at the vertex
    ax.add_patch(FancyArrowPatch((0, 0), (0, 0.62), arrowstyle="-|>", mutation_scale=14, lw=1.6, color="k", zorder=4))
    ax.add_patch(FancyArrowPatch((0, 0), (0.45, 0), arrowstyle="-|>", mutation_scale=14, lw=1.6, color="k", zorder=4))
    ax.text(0.03, 0.64, "+z (local)", fontsize=9, ha="left", va="bottom", zorder=5)
    ax.text(0.47, -0.02, "x", fontsize=9, ha="left", va="top", zorder=5)
    # the incoming light
    for xi in (0.55, 0.8):
        if forward:
            a, b = (xi, bottom + 0.15), (xi, 0.12 * xi * xi - 0.02)
        else:
            a, b = (xi, top - 0.15), (xi, 0.12 * xi * xi + 0.02)
        ax.add_patch(FancyArrowPatch(a, b, arrowstyle="-|>", mutation_scale=12, lw=1.2, color="goldenrod", zorder=4))
    ax.text(0.675, bottom + 0.05 if forward else top - 0.05, "light", color="darkgoldenrod", fontsize=9,
            ha="center", va="bottom" if forward else "top", zorder=5)
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(bottom, top)
    ax.set_aspect("auto")
    ax.axis("off")
    kind = "mirror" if sense.get("mirror") else "refracting surface"
    ax.set_title(title or f"Local frame of the analyzed {kind}: light arrives from the "
                          f"{sense.get('light_arrives_from', '?')}", fontsize=9)
    return save_png(fig, path)

"""``check_residual``: the figure of ``surfvar check`` — the measured residual over the footprint
and where it leaves the band's envelope."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import colorbar, fmt, grid_image, map_style, new_figure, save_png, symmetric_limits


def check_residual(result, path) -> Path:
    """Two panels over the beam footprint (local x, y, mm): left, the measured residual (µm, piston
    and tilt removed as the band aligns them); right, its margin to the envelope,
    ``min(upper − residual, residual − lower)`` (µm; negative = outside), with the excursions
    outlined in black and the largest excess starred. ``result``: a :class:`surfvar.shop.check.CheckResult`."""
    X, Y, mask = result.grid
    d = result.to_dict()
    r = result.residual_mm * 1e3
    up, lo = result.upper_mm * 1e3, result.lower_mm * 1e3
    with np.errstate(invalid="ignore"):
        margin = np.minimum(up - r, r - lo)
    bounded = np.isfinite(margin).any()
    fig = new_figure(12.0, 5.4)
    ax1 = fig.add_subplot(1, 2, 1)
    im = grid_image(ax1, X, Y, np.where(mask, r, np.nan), **map_style(np.where(mask, r, np.nan)))
    colorbar(fig, im, ax1, "measured residual (µm, sag along local +z)")
    ax1.set_title(f"measured residual, {d['alignment']} removed: PV {fmt(d['map']['pv_um'], 3)} µm, "
                  f"RMS {fmt(d['map']['rms_um'], 3)} µm", fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    if bounded:
        lim = symmetric_limits(np.where(mask, margin, np.nan))
        im2 = grid_image(ax2, X, Y, np.where(mask, margin, np.nan), cmap="RdBu", vmin=lim[0], vmax=lim[1])
        colorbar(fig, im2, ax2, "margin to the envelope (µm; < 0 outside)")
        out = mask & (margin < 0)
        if out.any():
            from matplotlib.lines import Line2D

            mz = np.where(mask, margin, np.nan)
            i = np.unravel_index(np.nanargmin(mz), mz.shape)
            for ax in (ax1, ax2):
                ax.contour(X, Y, mz, levels=[0.0], colors="k", linewidths=1.1)
                ax.plot([X[i]], [Y[i]], "*", color="k", ms=11, mec="w", mew=0.8)
            fig.legend(handles=[Line2D([], [], color="k", lw=1.1, label="edge of the excursions (outside beyond it)"),
                                Line2D([], [], color="k", marker="*", ls="", ms=9,
                                       label=f"largest excess {fmt(-mz[i], 3)} µm")],
                       loc="outside lower center", ncol=2, fontsize=8, frameon=False)
        verdict = ("inside the envelope" if d["inside_envelope"] else
                   f"outside by up to {fmt(d['max_excess_um'], 3)} µm at {d['excursion_points']} grid points")
        ax2.set_title(f"margin to the band's envelope: {verdict}", fontsize=9)
    else:
        ax2.text(0.5, 0.5, "unbounded band: no envelope\n(every error of the class passes)", ha="center",
                 va="center", transform=ax2.transAxes)
        ax2.set_title("margin to the envelope", fontsize=9)
    for ax in (ax1, ax2):
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm, surface local)")
        ax.set_ylabel("y (mm, surface local)")
        ax.grid(True, lw=0.3, alpha=0.5)
    b = d["band"]
    fig.suptitle(f"surfvar check — {Path(d['measured']).name} on surface {d['surface']} {d['surface_label']}, "
                 f"band {b['lo']:g}–{b['hi']:g}: worst real-ray PV {fmt(d['worst_pv_waves'], 4)} λ vs W "
                 f"{d['threshold_waves']:g} λ → {'PASS' if d['pass'] else 'FAIL'}", fontsize=10)
    return save_png(fig, path)

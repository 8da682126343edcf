"""Prescribed-wavefront inversion: the prescribed wavefront against what the surfaces recovered
by the real-ray method and by normal projection produce, with their residuals."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from .common import colorbar, fmt, new_figure, numeric_column, pupil_axes, pupil_image, read_csv, save_png, \
    symmetric_limits


INVERT_COLUMNS = ("px", "py", "prescribed_waves", "realray_waves", "normal_waves")


def pupil_area_weights(px, py, n: int = 401) -> np.ndarray:
    """Area weights (R,) of scattered pupil points: the share of the unit disk nearer to each
    point than to any other (a discrete Voronoi tessellation on an n × n raster), summing to 1.

    Lets a table without weights give area-weighted RMS values. Single rays can differ from the
    ring-cell weights of :func:`surfvar.sampling.polar_grid` (the raster is coarse next to a
    dense grid's small cells), but pupil means agree with the exact disk means
    (tests/test_plots.py states the tolerances).
    """
    from scipy.spatial import cKDTree

    px, py = np.asarray(px, float).ravel(), np.asarray(py, float).ravel()
    u = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    X, Y = np.meshgrid(u, u)
    inside = X * X + Y * Y <= 1.0
    _, idx = cKDTree(np.column_stack([px, py])).query(np.column_stack([X[inside], Y[inside]]))
    w = np.bincount(idx, minlength=px.size).astype(float)
    return w / w.sum()


def _weighted_stats(v: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """(RMS about the weighted mean, PV) of the finite values of ``v`` with weights ``w``."""
    ok = np.isfinite(v)
    if not ok.any():
        return math.nan, math.nan
    ww = w[ok] / w[ok].sum()
    m = float(ww @ v[ok])
    return math.sqrt(max(float(ww @ (v[ok] - m) ** 2), 0.0)), float(np.ptp(v[ok]))


INVERT_SURFACE_COLUMNS = ("x_mm", "y_mm", "realray_um", "normal_um")


def invert_maps(csv_path, path, title: str = "", surface_csv=None) -> Path:
    """Prescribed wavefront change versus what the recovered surfaces produce (paper Figs. 10-12).

    Reads a CSV with one row per pupil ray: ``px, py, prescribed_waves, realray_waves,
    normal_waves`` and optionally ``weights`` (the prescribed wavefront, and the wavefronts
    forward-traced with the surface recovered by the real-ray method and by normal projection,
    all in waves; the rays' pupil area weights). Top row: the three wavefronts
    on one symmetric diverging scale; bottom row: a summary, then the residuals (recovered −
    prescribed) of the two methods on a second shared scale, so the better method looks
    better at a glance. Each panel's RMS (about the weighted mean) and PV, from the per-ray
    values, are in its title; the weights are the table's ``weights`` column if it has one,
    else the rays' pupil areas (:func:`pupil_area_weights`), so a polar grid's crowding toward
    the centre does not bias the RMS.

    ``surface_csv`` (``invert_surface.csv``: ``x_mm, y_mm, realray_um, normal_um`` on a square
    grid over the footprint, NaN off it): a third row with the surface errors the two methods
    recovered (sag along the surface's local +z, one symmetric scale) and their difference.

    Returns
    -------
    Path
    """
    df = read_csv(csv_path, INVERT_COLUMNS, "inversion")
    px, py = numeric_column(df, "px", csv_path), numeric_column(df, "py", csv_path)
    if np.any(px * px + py * py > 1.0 + 1e-9):
        raise InputError(f"{csv_path}: px, py must lie in the unit pupil disk")
    vals = {c: numeric_column(df, c, csv_path) for c in INVERT_COLUMNS[2:]}
    if "weights" in df.columns:
        weights = numeric_column(df, "weights", csv_path)
        wnote = "RMS with the table's weights"
    else:
        weights = pupil_area_weights(px, py)
        wnote = "RMS weighted by ray pupil areas"
    maps, inside = {}, None
    for c, v in vals.items():
        maps[c], inside = pupil_image(px, py, v)
    res_rr = maps["realray_waves"] - maps["prescribed_waves"]
    res_np = maps["normal_waves"] - maps["prescribed_waves"]
    surf = None
    if surface_csv is not None:
        from .maps import read_map_grid

        surf = read_map_grid(surface_csv, INVERT_SURFACE_COLUMNS, "recovered surface map")
    n_rows = 3 if surf is not None else 2
    fig = new_figure(15.0, 9.6 if n_rows == 2 else 14.2)
    axes = [[fig.add_subplot(n_rows, 3, 3 * r + c + 1) for c in range(3)] for r in range(n_rows)]
    lo, hi = symmetric_limits(*vals.values())
    rlo, rhi = symmetric_limits(vals["realray_waves"] - vals["prescribed_waves"],
                                 vals["normal_waves"] - vals["prescribed_waves"])
    pres = vals["prescribed_waves"]
    panels = [
        (axes[0][0], maps["prescribed_waves"], pres, "prescribed wavefront", (lo, hi), "wavefront (waves)"),
        (axes[0][1], maps["realray_waves"], vals["realray_waves"], "recovered: real-ray method", (lo, hi),
         "wavefront (waves)"),
        (axes[0][2], maps["normal_waves"], vals["normal_waves"], "recovered: normal projection", (lo, hi),
         "wavefront (waves)"),
        (axes[1][1], res_rr, vals["realray_waves"] - pres, "residual: real-ray − prescribed", (rlo, rhi),
         "residual (waves)"),
        (axes[1][2], res_np, vals["normal_waves"] - pres, "residual: normal projection − prescribed",
         (rlo, rhi), "residual (waves)"),
    ]
    rms = {}
    for ax, Z, v, name, (a, b), cbl in panels:
        im = pupil_axes(ax, Z, a, b)
        r, pv = _weighted_stats(v, weights)
        rms[name] = r
        ax.set_title(f"{name}\nRMS {fmt(r)} λ, PV {fmt(pv)} λ", fontsize=9)
        colorbar(fig, im, ax, cbl)
    ax = axes[1][0]
    ax.axis("off")
    pr = rms["prescribed wavefront"]
    rr = rms["residual: real-ray − prescribed"]
    nr = rms["residual: normal projection − prescribed"]
    lines = [f"rays: {px.size}", wnote,
             "one colour scale per row",
             f"prescribed RMS: {fmt(pr)} λ",
             "",
             "residual RMS (% of prescribed)",
             f" real-ray:  {fmt(rr)} λ ({fmt(100 * rr / pr if pr else math.nan, 3)} %)",
             f" normal:    {fmt(nr)} λ ({fmt(100 * nr / pr if pr else math.nan, 3)} %)"]
    ax.text(0.0, 0.95, "\n".join(lines), transform=ax.transAxes, va="top", ha="left", fontsize=9,
            family="monospace", in_layout=False)
    if surf is not None:
        from .common import DIVERGING, grid_image

        X, Y = surf["x_mm"], surf["y_mm"]
        rr, nn = surf["realray_um"], surf["normal_um"]
        slo, shi = symmetric_limits(rr, nn)
        dlo, dhi = symmetric_limits(rr - nn)
        for a, Z, name, (u, v) in ((axes[2][0], rr, "recovered surface error: real-ray method", (slo, shi)),
                                   (axes[2][1], nn, "recovered surface error: normal projection", (slo, shi)),
                                   (axes[2][2], rr - nn, "real-ray − normal projection", (dlo, dhi))):
            im = grid_image(a, X, Y, Z, cmap=DIVERGING, vmin=u, vmax=v)
            fz = Z[np.isfinite(Z)]
            stat = (f"RMS {fmt(math.sqrt(float(np.mean(fz ** 2))))} µm, PV {fmt(float(np.ptp(fz)))} µm" if fz.size
                    else "no data")
            a.set_title(f"{name}\n{stat}", fontsize=9)
            a.set_aspect("equal")
            a.set_xlabel("x (mm, surface local)")
            a.set_ylabel("y (mm, surface local)")
            colorbar(fig, im, a, "sag along local +z (µm)")
    fig.suptitle(title or f"Prescribed wavefront recovery — {Path(csv_path).name}", fontsize=11)
    return save_png(fig, path)

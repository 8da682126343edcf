"""Surface-variation maps over the footprint: the upper and lower permissible surfaces and their
difference, read from a run directory's map CSV."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import InputError
from .common import (DIVERGING, colorbar, fmt, grid_image, map_style, new_figure, numeric_column, read_csv,
                     save_png, symmetric_limits)


VARIATION_COLUMNS = ("x_mm", "y_mm", "upper_um", "lower_um", "variation_um")


def read_map_grid(csv_path, columns: Sequence[str] = VARIATION_COLUMNS, what: str = "surface-variation map"):
    """Read a map CSV on a square grid (rows in C order) into 2-D arrays.

    Returns
    -------
    dict
        column name -> (n, n) array, with rows along y and columns along x (whichever of x/y the
        file varies fastest).
    """
    df = read_csv(csv_path, columns, what)
    N = len(df)
    n = math.isqrt(N)
    if n * n != N or n < 2:
        raise InputError(f"{csv_path}: {N} rows do not form a square grid (expected n × n rows in C order)")
    arrs = {c: numeric_column(df, c, csv_path).reshape(n, n) for c in columns}
    X, Y = arrs[columns[0]], arrs[columns[1]]
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise InputError(f"{csv_path}: {columns[0]} and {columns[1]} must be finite on every row")
    # x fastest: X repeats row after row and Y is constant along each row; y fastest: the reverse
    x_fast = np.allclose(X, X[:1, :]) and np.allclose(Y, Y[:, :1]) and not np.allclose(X, X[:, :1])
    y_fast = np.allclose(Y, Y[:1, :]) and np.allclose(X, X[:, :1]) and not np.allclose(Y, Y[:, :1])
    if y_fast and not x_fast:
        arrs = {c: a.T for c, a in arrs.items()}
    elif not x_fast:
        raise InputError(f"{csv_path}: {columns[0]}, {columns[1]} do not form a regular grid "
                         "(one of them must vary along rows, the other down columns)")
    return arrs


def _mm(v: float, extent: float) -> str:
    """A position (mm) to a ten-thousandth of the map's extent: no 0.0007678 for a point on the
    axis of a 100 mm map."""
    decimals = max(0, 3 - int(math.floor(math.log10(max(extent, 1e-12)))))
    return f"{v:.{decimals}f}"


def _extreme(X, Y, V, fn):
    """(value, x, y) of the nan-max or nan-min of V."""
    if not np.isfinite(V).any():
        return math.nan, math.nan, math.nan
    i = int(fn(V))
    return float(V.flat[i]), float(X.flat[i]), float(Y.flat[i])


def _material(sense: dict | None, sign: str) -> str:
    """"less material" / "more material" (the short form) for a + or − sag change."""
    if not sense:
        return ""
    text = sense.get("positive_sag" if sign == "+" else "negative_sag", "")
    return text.split(" (")[0]


def variation_maps(csv_path, path, title: str = "", piston_removed: bool = False, sense: dict | None = None) -> Path:
    """Upper, lower and width (upper − lower) maps over the footprint, in µm.

    Reads a map CSV (columns ``x_mm, y_mm, upper_um, lower_um, variation_um``; a square regular
    grid over the footprint in the surface's local x, y, NaN outside, rows in C order). Each map
    has its colour bar: the upper and the lower permissible surfaces share one symmetric
    diverging scale (so they compare directly); the width map (the room a surface has, upper −
    lower) is diverging about 0 when it crosses zero (the zero line is contoured) and sequential
    otherwise. The loosest (max) and tightest (min) width points are marked and listed. The width
    statistics in the title are over the grid points inside the footprint (an area-uniform
    sample): mean, RMS, range.

    ``sense`` (summary.yaml ``surface_sense``, :func:`surfvar.analysis.readout.surface_sense`):
    what a + and a − sag change mean as material on this surface; every map's colour bar and
    title say it (the upper map as "material removed" or "added", the lower map the other).

    ``piston_removed``: the same three maps less their mean over the footprint beside them, on ONE
    colour scale symmetric about zero, so the shapes compare at their true size (a width that is
    nearly constant shows as nearly white, as it is). The figure is then three rows (upper,
    lower, width) of two maps (as they are | less their mean), 9 × 11.5 in, so that printed at
    the width of an A4 or Letter page its labels stay 8 pt or larger.

    Returns
    -------
    Path
    """
    g = read_map_grid(csv_path)
    X, Y = g["x_mm"], g["y_mm"]
    U, L, V = g["upper_um"], g["lower_um"], g["variation_um"]
    plus, minus = _material(sense, "+"), _material(sense, "-")
    mat = f" — + {plus}, − {minus}" if sense else ""
    if piston_removed:
        fig = new_figure(9.0, 11.5)
        axes = [fig.add_subplot(3, 2, 1), fig.add_subplot(3, 2, 3), fig.add_subplot(3, 2, 5)]
        flat_axes = [fig.add_subplot(3, 2, 2), fig.add_subplot(3, 2, 4), fig.add_subplot(3, 2, 6)]
        fs, tick = 10, 9
    else:
        fig = new_figure(13.0, 4.8)
        axes = [fig.add_subplot(1, 3, i + 1) for i in range(3)]
        flat_axes = []
        fs, tick = 9, 8
    lo, hi = symmetric_limits(U, L)
    up_means = f" ({sense['upper']})" if sense else ""
    lo_means = f" ({sense['lower']})" if sense else ""
    for ax, Z, name in ((axes[0], U, f"upper permissible surface{up_means}"),
                        (axes[1], L, f"lower permissible surface{lo_means}")):
        im = grid_image(ax, X, Y, Z, cmap=DIVERGING, vmin=lo, vmax=hi)
        cb = colorbar(fig, im, ax, "sag change, local +z (µm)" + (f"\n+ {plus} / − {minus}" if sense else ""))
        cb.ax.tick_params(labelsize=tick)
        fin = Z[np.isfinite(Z)]
        stats = f"range {fmt(fin.min())} … {fmt(fin.max())} µm" if fin.size else "no data"
        ax.set_title(f"{name}\n{stats}", fontsize=fs)
    ax = axes[2]
    style = map_style(V)
    im = grid_image(ax, X, Y, V, **style)
    cb = colorbar(fig, im, ax, "width = upper − lower (µm)")
    cb.ax.tick_params(labelsize=tick)
    ext = float(max(np.ptp(X), np.ptp(Y)))
    vmax = _extreme(X, Y, V, np.nanargmax)
    vmin = _extreme(X, Y, V, np.nanargmin)
    fin = V[np.isfinite(V)]
    crosses = fin.size and fin.min() < 0 < fin.max()
    handles = []
    if crosses:
        ax.contour(X, Y, np.where(np.isfinite(V), V, np.nan), levels=[0.0], colors="k",
                   linewidths=1.0, linestyles="--")
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="k", ls="--", lw=1.0, label="width = 0"))
    if np.isfinite(vmax[0]):
        h1, = ax.plot([vmax[1]], [vmax[2]], marker="^", ms=10, mfc="white", mec="k", ls="none",
                      clip_on=False, zorder=5,
                      label=f"loosest {fmt(vmax[0])} µm at ({_mm(vmax[1], ext)}, {_mm(vmax[2], ext)}) mm")
        h2, = ax.plot([vmin[1]], [vmin[2]], marker="v", ms=10, mfc="k", mec="white", ls="none",
                      clip_on=False, zorder=5,
                      label=f"tightest {fmt(vmin[0])} µm at ({_mm(vmin[1], ext)}, {_mm(vmin[2], ext)}) mm")
        handles = [h1, h2] + handles
        fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 2), fontsize=fs - 1,
                   frameon=False)
    if fin.size:
        stats = (f"mean {fmt(fin.mean())} µm, RMS {fmt(math.sqrt(np.mean(fin ** 2)))} µm, "
                 f"range {fmt(np.ptp(fin))} µm")
        if crosses:
            stats += f"\ncrosses zero: {100.0 * np.mean(fin < 0):.1f} % of the footprint < 0"
    else:
        stats = "no data"
    scale_note = "" if style["cmap"] == DIVERGING else "\n(colour scale from the map's minimum)" if piston_removed else ""
    ax.set_title(f"width (the room a surface has)\n{stats}{scale_note}", fontsize=fs)
    if piston_removed:
        flat = []
        for Z in (U, L, V):
            fin_z = Z[np.isfinite(Z)]
            flat.append(Z - (fin_z.mean() if fin_z.size else 0.0))
        plo, phi = symmetric_limits(*flat)
        names = ("upper less its mean", "lower less its mean", "width less its mean")
        for i, (Z, name, a) in enumerate(zip(flat, names, flat_axes)):
            im = grid_image(a, X, Y, Z, cmap=DIVERGING, vmin=plo, vmax=phi)
            fz = Z[np.isfinite(Z)]
            rms = math.sqrt(float(np.mean(fz ** 2))) if fz.size else math.nan
            a.set_title(f"{name}\nRMS {fmt(rms)} µm, PV {fmt(np.ptp(fz) if fz.size else math.nan)} µm", fontsize=fs)
            cb = colorbar(fig, im, a, "less its mean (µm), one scale")
            cb.ax.tick_params(labelsize=tick)
    for a in axes + flat_axes:
        a.set_aspect("equal")
        a.set_xlabel("x (mm, surface local)", fontsize=fs)
        a.set_ylabel("y (mm, surface local)", fontsize=fs)
        a.tick_params(labelsize=tick)
    fig.suptitle((title or f"Permissible surface variation — {Path(csv_path).name}") + mat, fontsize=fs + 1)
    return save_png(fig, path)

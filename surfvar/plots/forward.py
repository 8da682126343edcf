"""The forward check of a band: each band surface on the analyzed surface, traced the normal way,
its wavefront PV per field against the threshold W."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .common import fmt, new_figure, numeric_column, read_csv, save_png

FORWARD_COLUMNS = ("field_x", "field_y", "side", "pv_waves")


SIDES = (("upper", "^", "tab:blue", -0.12, "upper band surface"), ("lower", "v", "tab:green", 0.12, "lower band surface"),
         ("worst", "D", "tab:purple", 0.0, "worst error of the band found inside the envelope (real rays)"))


def forward_pv(csv_path, path, threshold: float, nominal_pv=None, field_kind: str = "angle",
               title: str = "", reference: str = "chief") -> Path:
    """Wavefront PV per field of the band's checked surfaces against W (waves).

    Reads a forward CSV (``field_x, field_y, side, pv_waves[, rms_waves]``, one row per field
    and side, as ``RUN_DIR/forward/<key>.csv``): a paper band's ``upper`` and ``lower`` surfaces
    traced the normal way (▲ ▼), or a guaranteed band's ``worst`` rows (◆: per field, the worst
    error of the band found inside the envelope, traced with real rays). Fields are numbered in
    the order of the file (the analysis' field grid); the nominal PV per field (○, when
    ``nominal_pv`` is given, same order and on the same reference), the threshold as a red
    line; points above W are filled red. ``reference`` names the PV's reference on the y axis:
    ``chief`` (a surface traced the normal way: PV to its chief ray), ``best-tilt`` or ``fixed``
    (a guaranteed band's class). The worst field's coordinates are in the title.

    Returns
    -------
    Path
    """
    threshold = float(threshold)
    if not threshold > 0:
        raise InputError(f"forward_pv: threshold must be a positive number of waves, got {threshold}")
    df = read_csv(csv_path, FORWARD_COLUMNS, "forward check")
    fx, fy = numeric_column(df, "field_x", csv_path), numeric_column(df, "field_y", csv_path)
    pv = numeric_column(df, "pv_waves", csv_path)
    side = df["side"].astype(str).str.strip().to_numpy()
    unknown = sorted(set(side) - {s[0] for s in SIDES})
    if unknown:
        raise InputError(f"{csv_path}: column side holds {', '.join(map(repr, unknown))}; expected upper, lower or worst")
    fields: list[tuple[float, float]] = []
    for a, b in zip(fx, fy):
        if (a, b) not in fields:
            fields.append((a, b))
    index = {f: i for i, f in enumerate(fields)}
    fi = np.array([index[(a, b)] for a, b in zip(fx, fy)])
    nF = len(fields)
    fig = new_figure(max(7.0, min(14.0, 3.0 + 0.22 * nF)), 4.6)
    ax = fig.add_subplot(1, 1, 1)
    unit = "°" if field_kind == "angle" else " mm"
    worst = None
    for name, marker, colour, dx, label in SIDES:
        sel = side == name
        if not sel.any():
            continue
        v, i = pv[sel], fi[sel]
        over = v > threshold
        ax.plot(i + dx, v, marker, ls="none", color=colour, ms=5, label=label)
        if over.any():
            ax.plot(i[over] + dx, v[over], marker, ls="none", color="crimson", ms=6)
        j = int(np.nanargmax(v)) if np.isfinite(v).any() else None
        if j is not None and (worst is None or v[j] > worst[0]):
            worst = (float(v[j]), name, fields[int(i[j])])
    if nominal_pv is not None:
        nom = np.asarray(nominal_pv, float).ravel()
        if nom.size == nF:
            ax.plot(np.arange(nF), nom, "o", mfc="none", mec="0.4", ms=5, ls="none", label="nominal")
    ax.axhline(threshold, color="crimson", lw=1.4, ls="--", label=f"W = {fmt(threshold)} λ")
    ax.set_xlim(-0.7, nF - 0.3)
    top = max(threshold, float(np.nanmax(pv)) if np.isfinite(pv).any() else threshold)
    ax.set_ylim(0.0, 1.18 * top)
    ticks = np.arange(nF)
    ax.set_xticks(ticks)
    ax.set_xticklabels([f"{fmt(a, 3)},{fmt(b, 3)}" for a, b in fields], rotation=90, fontsize=7)
    ax.set_xlabel(f"field (x, y in{unit.strip() and ' ' + unit.strip() or ''}), in the order of the forward check")
    ref_label = {"chief": "PV to chief", "best-tilt": "PV, best-tilt reference", "fixed": "PV, fixed reference"}
    ax.set_ylabel(f"wavefront {ref_label.get(reference, 'PV, ' + str(reference) + ' reference')} (waves)")
    ax.grid(True, axis="y", lw=0.3, alpha=0.6)
    ax.legend(fontsize=8, loc="lower right", ncol=2, framealpha=0.9)
    finite = np.isfinite(pv)
    n_over = int(np.sum(pv[finite] > threshold))
    head = title or "Forward check"
    if worst:
        sub = (f"worst {fmt(worst[0], 4)} λ ({worst[1]}, field {fmt(worst[2][0], 3)}{unit}, "
               f"{fmt(worst[2][1], 3)}{unit})")
        sub += f"; {n_over} of {int(finite.sum())} points above W" if n_over else "; every field within W"
    else:
        sub = "no finite PV (rays lost in every field)"
    if (~finite).any() and worst:
        sub += f"; {int((~finite).sum())} with lost rays"
    ax.set_title(f"{head}\n{sub}", fontsize=9)
    return save_png(fig, path)

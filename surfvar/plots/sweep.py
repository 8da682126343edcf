"""The band sweep: surface-variation RMS against the achieved SlopeRMS, read from ``sweep.csv``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import fmt, new_figure, numeric_column, read_csv, save_png


SWEEP_COLUMNS = ("band_lo", "band_hi", "slope_upper_urad", "slope_lower_urad", "variation_rms_um",
                 "variation_pv_um", "loosest_um", "tightest_um", "kind")


def _band_kind(kind: str) -> str:
    k = str(kind).strip().lower()
    if "freq" in k or "cyc" in k:
        return "frequency"
    if "slope" in k or "urad" in k or "rad" in k:
        return "slope"
    return k or "slope"


def _curves(ax, x, ok, num, label: str) -> None:
    """The variation RMS (bold) and its loosest / tightest values (thin) at positions ``x[ok]``."""
    ax.plot(x[ok], num["variation_rms_um"][ok], "o-", color="tab:blue", ms=5, lw=1.6, label=label, zorder=3)
    for col, style, lab in (("loosest_um", "^--", "loosest (max)"), ("tightest_um", "v--", "tightest (min)")):
        v = num[col]
        k = ok[np.isfinite(v[ok])]
        if k.size:
            ax.plot(x[k], v[k], style, color="0.45", lw=0.8, ms=4, label=lab, zorder=2)


def sweep_curve(csv_path, path, title: str = "") -> Path:
    """Variation RMS (µm) versus SlopeRMS (µrad) over a sweep of bands (paper Fig. 14).

    Reads ``sweep.csv`` (columns ``band_lo, band_hi, slope_upper_urad, slope_lower_urad,
    variation_rms_um, variation_pv_um, loosest_um, tightest_um, kind``). The x position of a band
    is its achieved SlopeRMS, the mean of the upper and lower solutions' Eq. 8 slopes (their
    spread drawn as a horizontal bar). For slope bands (``kind`` containing "slope") the band
    interval [band_lo, band_hi] µrad is drawn as a shaded bar at the band's height; for
    spatial-frequency bands (``kind`` containing "freq") each point is labelled with its
    interval in cycles per footprint diameter. The loosest and tightest variation values are
    drawn thin for reference.

    Returns
    -------
    Path
    """
    df = read_csv(csv_path, SWEEP_COLUMNS, "band sweep")
    num = {c: numeric_column(df, c, csv_path) for c in SWEEP_COLUMNS if c != "kind"}
    kinds = [_band_kind(k) for k in df["kind"].astype(str)]
    if "envelope" in df.columns and (df["envelope"].astype(str) == "guaranteed").all():
        return _guaranteed_curve(df, num, kinds, path, title)
    su, sl = num["slope_upper_urad"], num["slope_lower_urad"]
    s = np.where(np.isfinite(su) & np.isfinite(sl), 0.5 * (su + sl), np.where(np.isfinite(su), su, sl))
    # bands whose achieved slope is unknown sit at the slope-band centre
    centre = 0.5 * (num["band_lo"] + num["band_hi"])
    slope_band = np.array([k == "slope" for k in kinds])
    s = np.where(np.isfinite(s), s, np.where(slope_band, centre, np.nan))
    order = np.argsort(np.where(np.isfinite(s), s, np.inf), kind="stable")
    rms = num["variation_rms_um"]
    fig = new_figure(8.0, 5.2)
    ax = fig.add_subplot(1, 1, 1)
    ok = order[np.isfinite(s[order]) & np.isfinite(rms[order])]
    for i in ok:
        if slope_band[i] and np.isfinite(num["band_lo"][i]) and np.isfinite(num["band_hi"][i]):
            ax.plot([num["band_lo"][i], num["band_hi"][i]], [rms[i], rms[i]], color="tab:blue", lw=6,
                    alpha=0.18, solid_capstyle="butt", zorder=1)
        if np.isfinite(su[i]) and np.isfinite(sl[i]):
            ax.plot([min(su[i], sl[i]), max(su[i], sl[i])], [rms[i], rms[i]], color="tab:blue", lw=1.0,
                    zorder=2)
    _curves(ax, s, ok, num, "width RMS (upper − lower)")
    for i in ok:
        if kinds[i] != "slope":
            unit = "cyc/D" if kinds[i] == "frequency" else kinds[i]
            ax.annotate(f"{fmt(num['band_lo'][i])}–{fmt(num['band_hi'][i])} {unit}", (s[i], rms[i]),
                        xytext=(5, 6), textcoords="offset points", fontsize=7, color="0.2")
    if slope_band[ok].any():
        from matplotlib.patches import Patch

        h, lab = ax.get_legend_handles_labels()
        h.append(Patch(color="tab:blue", alpha=0.18))
        lab.append("slope band interval")
        ax.legend(h, lab, fontsize=8, loc="best")
    else:
        ax.legend(fontsize=8, loc="best")
    ax.set_xlabel("SlopeRMS, Eq. 8 (µrad)")
    ax.set_ylabel("envelope width upper − lower (µm)")
    ax.set_ylim(bottom=min(0.0, float(np.nanmin(num["tightest_um"][ok])) if ok.size and
                           np.isfinite(num["tightest_um"][ok]).any() else 0.0))
    xr = [float(np.nanmax(s[ok]))] if ok.size else [1.0]
    if slope_band[ok].any():
        xr.append(float(np.nanmax(num["band_hi"][ok][slope_band[ok]])))
    ax.set_xlim(0.0, 1.12 * max(max(xr), 1e-9))
    ax.grid(True, lw=0.3, alpha=0.6)
    n_bands = len(df)
    ax.set_title(f"{title or 'Envelope width versus SlopeRMS'}\n{n_bands} band(s); x = mean achieved "
                 "SlopeRMS of the upper and lower solutions (bar: their spread)", fontsize=9)
    return save_png(fig, path)


def _guaranteed_curve(df, num, kinds, path, title: str) -> Path:
    """The sweep of a guaranteed run: the envelope's width (RMS, loosest, tightest) against the
    band's upper edge — the SlopeRMS cap of its class (slope bands) or its upper frequency. Bands
    that any error of theirs passes (unbounded) have no map: they are a shaded span over their
    interval, never a marker at some height (which would read as a width)."""
    x = num["band_hi"]
    unb = np.array([str(v).strip().lower() in ("true", "1") for v in df.get("unbounded", ["False"] * len(df))])
    rms = num["variation_rms_um"]
    order = np.argsort(x, kind="stable")
    fig = new_figure(8.0, 5.2)
    ax = fig.add_subplot(1, 1, 1)
    ok = order[~unb[order] & np.isfinite(rms[order])]
    _curves(ax, x, ok, num, "width RMS (upper − lower)")
    top = float(np.nanmax(num["loosest_um"][ok])) * 1.15 if ok.size else 1.0
    if unb.any():
        # no value to draw: a shaded span over each such band's interval, labelled, not a marker
        # (a marker at some height would read as a width)
        from matplotlib.patches import Patch

        lo_e = num["band_lo"]
        for i in np.flatnonzero(unb):
            a = float(lo_e[i]) if np.isfinite(lo_e[i]) else 0.0
            ax.axvspan(a, float(x[i]), color="tab:green", alpha=0.14, lw=0, zorder=0)
        first, last = float(np.nanmin(np.where(unb, lo_e, np.inf))), float(np.nanmax(np.where(unb, x, -np.inf)))
        xmax = max(float(np.nanmax(x)) if np.isfinite(x).any() else 1.0, 1e-9)
        ax.text(last + 0.01 * xmax, 0.5 * top, "← unbounded: any error\n   of the band passes (no map)",
                ha="left", va="center", fontsize=8, color="darkgreen", zorder=4,
                bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.85))
        ax.add_artist(ax.legend(handles=[Patch(color="tab:green", alpha=0.3, label="unbounded band (no map; not a value)")],
                                fontsize=8, loc="upper right"))
    slope = all(k == "slope" for k in kinds)
    ax.set_xlabel("band's SlopeRMS cap, upper edge (µrad)" if slope else "band's upper frequency (cycles per diameter)")
    ax.set_ylabel("guaranteed envelope width (µm)")
    ax.set_ylim(0.0, top * 1.08)
    ax.set_xlim(0.0, 1.08 * max(float(np.nanmax(x)) if np.isfinite(x).any() else 1.0, 1e-9))
    ax.grid(True, lw=0.3, alpha=0.6)
    if ok.size:
        ax.legend(fontsize=8, loc="lower left")
    ax.set_title(f"{title or 'Guaranteed envelope versus the band'}\n{len(df)} band(s); every error of a band "
                 "that lies between its maps keeps PV ≤ W", fontsize=9)
    return save_png(fig, path)

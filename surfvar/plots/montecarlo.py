"""Monte Carlo figures: the worst-field PV histogram and empirical CDF of one run with the
threshold and the yield, and two runs (band method, traditional tolerance) overlaid."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from .common import fmt, new_figure, numeric_column, read_csv, save_png


def _threshold(value, who: str) -> float:
    """W_exp as a float, or an InputError naming the figure function if it is not a positive number."""
    threshold = float(value)
    if not (threshold > 0 and math.isfinite(threshold)):
        raise InputError(f"{who}: threshold must be a positive number of waves, got {threshold}")
    return threshold


def _read_pv(csv_path, with_drawn: bool = False):
    """(worst PV per trial (T,), per-(trial, field) PV (T, F) or None); with ``with_drawn`` also
    the worst PV of every drawn trial (the band sampler's CSV lists rejected ones too; None for a
    CSV without an ``accepted`` column)."""
    df = read_csv(csv_path, ("trial", "worst_pv_waves"), "Monte Carlo trial")
    worst = numeric_column(df, "worst_pv_waves", csv_path)
    fcols = [c for c in df.columns if c.startswith("pv_f") and c[4:].isdigit()]
    fcols.sort(key=lambda c: int(c[4:]))
    per = np.column_stack([numeric_column(df, c, csv_path) for c in fcols]) if fcols else None
    drawn = None
    if "accepted" in df.columns:      # the band sampler lists every drawn error: show the accepted ones
        keep = numeric_column(df, "accepted", csv_path) > 0
        drawn = worst
        worst, per = worst[keep], (per[keep] if per is not None else None)
    return (worst, per, drawn) if with_drawn else (worst, per)


def _rate(k: int, n: int) -> str:
    """"98.5 % (197 of 200; 95 % CI 96.1–99.6 %)": never a share without its count and interval."""
    from ..analysis.readout import rate_text

    return rate_text(k, n)


def _yield(values: np.ndarray, threshold: float) -> tuple[float, int, int]:
    """(share ≤ threshold, count ≤ threshold, count of finite values). NaN counts as a failure:
    a trial whose PV could not be computed (lost rays) did not pass."""
    v = np.asarray(values, float).ravel()
    n = v.size
    k = int(np.sum(np.isfinite(v) & (v <= threshold)))
    return (k / n if n else math.nan), k, n


def _ecdf(v: np.ndarray):
    v = np.sort(v[np.isfinite(v)])
    return v, np.arange(1, v.size + 1) / max(v.size, 1)


def _bins(arrays, threshold: float, n_max: int = 50) -> np.ndarray:
    allv = np.concatenate([np.asarray(a, float).ravel() for a in arrays])
    allv = allv[np.isfinite(allv)]
    if allv.size == 0:
        return np.linspace(0, max(threshold, 1e-9) * 1.5, 11)
    lo, hi = min(allv.min(), threshold), max(allv.max(), threshold)
    if hi <= lo:
        hi = lo + max(abs(lo) * 0.01, 1e-9)
    n = int(np.clip(np.histogram_bin_edges(allv, bins="auto").size - 1, 10, n_max))
    return np.linspace(lo, hi, n + 1)


def pv_histograms(csv_path, path, threshold: float, title: str = "") -> Path:
    """Monte Carlo worst-field PV: histogram and empirical CDF with the threshold (Figs. 16-17).

    Reads a per-trial CSV (``trial, worst_pv_waves`` and optionally per-field ``pv_f0, pv_f1,
    ...``). Left: histogram of the worst-field PV (waves) with the threshold W_exp marked.
    Right: empirical CDF of the worst-field PV (and of all (trial, field) PVs when the per-field
    columns exist) with the threshold and the yields written on the plot: the share of trials
    whose worst field PV ≤ W_exp, and the share of (trial, field) pairs ≤ W_exp. A trial whose
    PV is NaN (rays lost) counts as a failure.

    Returns
    -------
    Path
    """
    threshold = _threshold(threshold, "pv_histograms")
    worst, per, drawn = _read_pv(csv_path, with_drawn=True)
    y_w, k_w, n_w = _yield(worst, threshold)
    fig = new_figure(12.0, 4.8)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    bins = _bins([worst] + ([per] if per is not None else []), threshold)
    ax1.hist(worst[np.isfinite(worst)], bins=bins, color="tab:blue", alpha=0.8, edgecolor="white",
             linewidth=0.4, label="worst field per trial")
    ax1.axvline(threshold, color="crimson", lw=1.5, ls="--", label=f"threshold W_exp = {fmt(threshold)} λ")
    ax1.set_xlabel("wavefront PV, worst field (waves)")
    ax1.set_ylabel("trials")
    ax1.legend(fontsize=8, loc="best")
    ax1.grid(True, lw=0.3, alpha=0.5)
    nan_w = int(np.sum(~np.isfinite(worst)))
    ax1.set_title(f"histogram of worst-field PV ({n_w} trials"
                  + (f", {nan_w} with lost rays" if nan_w else "") + ")", fontsize=9)
    xs, ps = _ecdf(worst)
    ax2.step(xs, 100.0 * ps * (xs.size / n_w if n_w else 1.0), where="post", color="tab:blue", lw=1.5,
             label="worst field per trial")
    if drawn is None:
        text = [f"yield (worst field ≤ W_exp):\n  {_rate(k_w, n_w)}"]
    else:
        n_d = drawn.size
        k_all = int(np.sum(np.isfinite(drawn) & (drawn <= threshold)))
        text = [f"accepted (inside the envelope):\n  {_rate(n_w, n_d)}",
                f"escape (accepted, PV > W_exp):\n  {_rate(n_w - k_w, n_w)}",
                f"process yield (all drawn, PV ≤ W_exp):\n  {_rate(k_all, n_d)}"]
    if per is not None:
        y_p, k_p, n_p = _yield(per, threshold)
        xa, pa = _ecdf(per.ravel())
        ax2.step(xa, 100.0 * pa * (xa.size / n_p if n_p else 1.0), where="post", color="tab:green",
                 lw=1.0, label=f"all (trial, field) pairs, {per.shape[1]} field{'' if per.shape[1] == 1 else 's'}")
        text.append(f"(trial, field) pairs ≤ W_exp:\n  {_rate(k_p, n_p)}")
    ax2.axvline(threshold, color="crimson", lw=1.5, ls="--")
    ax2.axhline(100.0 * y_w, color="tab:blue", lw=0.6, ls=":")
    ax2.text(0.98, 0.04, "\n".join(text), transform=ax2.transAxes, ha="right", va="bottom", fontsize=8,
             bbox=dict(boxstyle="round", fc="white", ec="0.6", alpha=0.9))
    ax2.set_xlabel("wavefront PV (waves)")
    ax2.set_ylabel("cumulative share of trials (%)")
    ax2.set_ylim(0, 102)
    ax2.set_xlim(bins[0], bins[-1])
    ax2.legend(fontsize=8, loc="center right")
    ax2.grid(True, lw=0.3, alpha=0.5)
    ax2.set_title("empirical CDF with the threshold", fontsize=9)
    head = (f"yield {_rate(k_w, n_w)}" if drawn is None else
            f"{n_w} of {drawn.size} drawn accepted; escape {_rate(n_w - k_w, n_w)}")
    fig.suptitle(f"{title or 'Monte Carlo wavefront PV'} — W_exp = {fmt(threshold)} λ\n{head}", fontsize=10)
    return save_png(fig, path)


def pv_compare(csv_band, csv_traditional, path, threshold: float, title: str = "",
               labels: tuple[str, str] = ("band method (envelope)", "traditional (Zernike RMS)")) -> Path:
    """Overlay the worst-field PV of two Monte Carlo runs: the band method and the traditional
    irregularity tolerance (paper Figs. 16 vs 17). Left: histograms on common bins; right:
    empirical CDFs; the threshold is marked and each run's yield is in its legend entry.

    Returns
    -------
    Path
    """
    threshold = _threshold(threshold, "pv_compare")
    runs = [(labels[0], _read_pv(csv_band)[0], "tab:blue"), (labels[1], _read_pv(csv_traditional)[0], "tab:orange")]
    fig = new_figure(12.0, 4.8)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    bins = _bins([r[1] for r in runs], threshold)
    for name, v, colour in runs:
        y, k, n = _yield(v, threshold)
        lab = f"{name}: yield {_rate(k, n)}"
        ax1.hist(v[np.isfinite(v)], bins=bins, histtype="stepfilled", alpha=0.35, color=colour, label=lab)
        ax1.hist(v[np.isfinite(v)], bins=bins, histtype="step", color=colour, lw=1.2)
        xs, ps = _ecdf(v)
        ax2.step(xs, 100.0 * ps * (xs.size / n if n else 1.0), where="post", color=colour, lw=1.5, label=lab)
    for ax, where in ((ax1, "upper right"), (ax2, "lower right")):
        ax.axvline(threshold, color="crimson", lw=1.5, ls="--", label=f"W_exp = {fmt(threshold)} λ")
        ax.set_xlabel("wavefront PV, worst field (waves)")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(fontsize=8, loc=where, framealpha=0.9)
    ax1.set_ylabel("trials")
    ax2.set_ylabel("cumulative share of trials (%)")
    ax2.set_ylim(0, 102)
    ax2.set_xlim(bins[0], bins[-1])
    ax1.set_title("histograms", fontsize=9)
    ax2.set_title("empirical CDFs", fontsize=9)
    fig.suptitle(title or f"Monte Carlo: band method vs traditional tolerance — W_exp = {fmt(threshold)} λ",
                 fontsize=11)
    return save_png(fig, path)


def montecarlo_figures(run_dir, doc: dict | None = None) -> list[tuple[str, Path]]:
    """The Monte Carlo figures of a run directory, drawn the one way ``surfvar montecarlo`` and
    ``surfvar report`` both use: the PV histograms of every band's trials, those of the
    traditional trials at σ_90, and every band against the traditional tolerance, titled with the
    system, surface, band and PV reference, at the threshold W_exp of the Monte Carlo.

    ``doc`` is the content of the run's montecarlo.yaml (read from the run directory when not
    given; without that file there are no figures). Returns ``(caption, path)`` pairs in that
    order, the files in ``figures/`` (names: :class:`surfvar.analysis.rundir.RunDir`).
    """
    from ..analysis.rundir import RunDir

    rd = RunDir(run_dir)
    if doc is None:
        import yaml

        if not rd.montecarlo_yaml.is_file():
            return []
        doc = yaml.safe_load(rd.montecarlo_yaml.read_text(encoding="utf-8"))
    threshold = float(doc["threshold_waves"])
    name = doc.get("system") or "system"
    trad = rd.traditional_trials
    with_trad = trad.is_file() and "traditional" in doc
    out = []
    for bd in doc["bands"]:
        b = bd["band"]
        csv = rd.trials_csv(bd["key"])
        out.append((f"Monte Carlo {csv.stem}", pv_histograms(
            csv, rd.trials_figure(bd["key"]), threshold,
            f"{name} surface {doc['surface']}: envelope Monte Carlo, band {b['lo']:g}:{b['hi']:g} "
            f"{b['unit'].replace('urad', 'µrad')} (PV to the {bd.get('reference', 'chief')} reference)")))
    if with_trad:
        td = doc["traditional"]
        out.append((f"Monte Carlo {trad.stem}", pv_histograms(
            trad, rd.trials_figure("traditional"), threshold,
            f"{name} surface {doc['surface']}: traditional irregularity at σ_90 = {td['sigma_90_um']:.4g} µm RMS "
            f"(PV to the {td.get('reference', 'chief')} reference)")))
        for bd in doc["bands"]:
            out.append((f"Monte Carlo {bd['key']} vs traditional", pv_compare(
                rd.trials_csv(bd["key"]), trad, rd.compare_figure(bd["key"]), threshold)))
    return out

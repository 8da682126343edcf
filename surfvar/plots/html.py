"""HTML pages, self-contained (inline CSS, no scripts, no external resources), built from plain
Python strings.

* :func:`run_report`: the report of an analysis run directory (``report.html``): the system, W,
  bands and a results table per band at the top, warnings for results that break their own
  bounds, the figures embedded (PNG data URIs) next to their numbers, raw inputs collapsed.
* :func:`html_report`: a generic page of figures (relative links) and a summary's numbers.
"""
from __future__ import annotations

import html
import math
import os
from pathlib import Path
from typing import Iterable

import numpy as np

from .common import fmt


def _flatten(d, prefix: str = "", depth: int = 0) -> list[tuple[str, str]]:
    """(dotted key, display value) rows of the scalars of a nested summary dict."""
    rows: list[tuple[str, str]] = []
    for k, v in (d.items() if isinstance(d, dict) else []):
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            if depth < 4:
                rows.extend(_flatten(v, key + ".", depth + 1))
            else:
                rows.append((key, f"{{{len(v)} entries}}"))
        elif isinstance(v, (list, tuple, np.ndarray)):
            seq = list(np.asarray(v).ravel()) if isinstance(v, np.ndarray) else list(v)
            if all(not isinstance(e, (dict, list, tuple)) for e in seq) and len(seq) <= 12:
                rows.append((key, ", ".join(_display(e) for e in seq)))
            elif seq and all(isinstance(e, dict) for e in seq) and len(seq) <= 12 and depth < 4:
                for i, e in enumerate(seq):
                    rows.extend(_flatten(e, f"{key}[{i}].", depth + 1))
            else:
                rows.append((key, f"[{len(seq)} values]"))
        else:
            rows.append((key, _display(v)))
    return rows


def _display(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return fmt(float(v), 6) if math.isfinite(v) else str(float(v))
    if v is None:
        return "–"
    return str(v)


def html_report(run_dir, figures: Iterable[tuple[str, str | os.PathLike]], summary: dict,
                title: str | None = None, filename: str = "report.html") -> Path:
    """Write ``run_dir/report.html``: the figures (relative ``<img>`` links) with their titles and
    a table of the summary's numbers (nested keys dotted), in one self-contained page (inline CSS,
    no scripts, no external resources). Written atomically.

    Parameters
    ----------
    run_dir : str or Path
        The run directory; image links are relative to it.
    figures : iterable of (title, png_path)
        Figures in display order. A missing PNG is listed with a note instead of a broken image.
    summary : dict
        Key numbers (nested dicts/lists of scalars are flattened).

    Returns
    -------
    Path
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    out = run_dir / filename
    summary = summary or {}
    heading = title or str(summary.get("title") or summary.get("system") or "surfvar report")
    esc = html.escape
    parts = [
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        f"<title>{esc(heading)}</title>",
        "<style>body{font-family:system-ui,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1150px;"
        "color:#222;padding:0 1em}h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em}"
        "table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ccc;padding:.25em .6em;"
        "text-align:left}td.v{font-family:ui-monospace,Menlo,monospace}tr:nth-child(even){background:#f6f6f6}"
        "figure{margin:1em 0}img{max-width:100%;border:1px solid #ddd}figcaption{color:#555;font-size:.9em}"
        "nav a{margin-right:1em}</style>",
        "</head>", "<body>", f"<h1>{esc(heading)}</h1>",
    ]
    figs = [(str(t), Path(p)) for t, p in figures]
    if figs:
        parts.append("<nav>" + "".join(f'<a href="#fig{i}">{esc(t)}</a>' for i, (t, _) in enumerate(figs)) + "</nav>")
    rows = _flatten(summary)
    if rows:
        parts += ["<h2>Summary</h2>", "<table>", "<tr><th>quantity</th><th>value</th></tr>"]
        parts += [f'<tr><td>{esc(k)}</td><td class="v">{esc(v)}</td></tr>' for k, v in rows]
        parts.append("</table>")
    if figs:
        parts.append("<h2>Figures</h2>")
    for i, (t, p) in enumerate(figs):
        # a relative path is taken relative to the run directory, or else to the working directory
        full = p if p.is_absolute() or (run_dir / p).exists() or not p.exists() else p.resolve()
        full = full if full.is_absolute() else run_dir / full
        rel = os.path.relpath(full.resolve(), run_dir.resolve()).replace(os.sep, "/")
        parts.append(f'<figure id="fig{i}">')
        if full.is_file():
            parts.append(f'<img src="{esc(rel, quote=True)}" alt="{esc(t, quote=True)}">')
        else:
            parts.append(f"<p><em>figure not found: {esc(rel)}</em></p>")
        parts.append(f"<figcaption>{esc(t)}</figcaption></figure>")
    parts += ["</body>", "</html>", ""]
    text = "\n".join(parts)
    from ..native import atomic_write

    return atomic_write(out, lambda fh: fh.write(text.encode("utf-8")), binary=True)


# ---------------------------------------------------------------------------------------------
# the report of an analysis run directory
# ---------------------------------------------------------------------------------------------

_CSS = """
:root{--ink:#1d232a;--muted:#5b6570;--line:#d5dbe1;--bad:#b3261e;--badbg:#fdecea;--ok:#1e6b3a;--okbg:#e8f4ec;
--card:#f7f9fb}
*{box-sizing:border-box}
body{font-family:system-ui,-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;color:var(--ink);margin:0;
background:#fff;line-height:1.35}
main{max-width:1320px;margin:0 auto;padding:18px 22px 40px}
h1{font-size:1.45em;margin:0 0 4px}
h2{font-size:1.15em;margin:26px 0 8px;padding-bottom:4px;border-bottom:2px solid var(--line)}
h3{font-size:1em;margin:0 0 6px}
p.facts{margin:2px 0;color:var(--muted);font-size:.92em}
p.facts b{color:var(--ink);font-weight:600}
.warn{background:var(--badbg);border-left:5px solid var(--bad);color:var(--bad);padding:8px 12px;margin:10px 0;
font-size:.93em}
.warn b{font-weight:700}.warn ul{margin:2px 0 0 0;padding-left:20px}
.note{background:#fff8e1;border-left:5px solid #e69500;padding:6px 12px;margin:8px 0;font-size:.9em}
.cards{display:grid;grid-template-columns:repeat(auto-fit,minmax(300px,1fr));gap:12px;margin-top:12px}
.card{background:var(--card);border:1px solid var(--line);border-radius:6px;padding:10px 12px}
.card.bad{border-color:var(--bad);box-shadow:0 0 0 1px var(--bad) inset}
.badge{display:inline-block;font-size:.75em;font-weight:700;padding:1px 7px;border-radius:10px;margin-left:6px;
vertical-align:2px}
.badge.ok{background:var(--okbg);color:var(--ok)}.badge.bad{background:var(--bad);color:#fff}
.badge.info{background:#e3ecf7;color:#1f4e8c}
table.kv{border-collapse:collapse;width:100%;font-size:.88em}
table.kv td{padding:2px 4px;border-bottom:1px solid #e6eaee;vertical-align:top}
table.kv td.k{color:var(--muted);width:46%}
table.kv td.v{font-variant-numeric:tabular-nums;font-weight:600}
table.kv td.v.bad,span.bad{color:var(--bad)}
table.kv td.v small{font-weight:400;color:var(--muted)}
.pass{background:var(--okbg);color:var(--ok);padding:8px 10px;border-radius:4px;font-weight:600;margin:6px 0}
.grid2>.card{position:sticky;top:8px}
.grid2{display:grid;grid-template-columns:minmax(280px,340px) 1fr;gap:14px;align-items:start}
.figs{display:grid;grid-template-columns:repeat(auto-fit,minmax(520px,1fr));gap:12px}
figure{margin:0;border:1px solid var(--line);border-radius:4px;padding:6px;background:#fff}
figure img{width:100%;height:auto;display:block}
figcaption{color:var(--muted);font-size:.84em;margin-top:4px}
figure.wide{grid-column:1/-1}
details{margin-top:26px;border:1px solid var(--line);border-radius:4px;padding:6px 12px}
details summary{cursor:pointer;font-weight:600}
table.raw{border-collapse:collapse;font-size:.8em;margin:8px 0}
table.raw td,table.raw th{border:1px solid #e1e5e9;padding:2px 6px;text-align:left}
table.raw td.m{font-family:ui-monospace,Menlo,Consolas,monospace}
nav{font-size:.86em;margin-top:8px}nav a{margin-right:12px;color:#1f4e8c}
footer{color:var(--muted);font-size:.8em;margin-top:22px}
table.cond{border-collapse:collapse;width:100%;font-size:.86em;margin:6px 0 10px}
table.cond td{padding:3px 6px;border-bottom:1px solid #e6eaee;vertical-align:top}
table.cond td.k{color:var(--muted);width:14%;white-space:nowrap}
.sense{background:#eef4fb;border-left:5px solid #1f4e8c;padding:6px 12px;margin:8px 0;font-size:.9em}
section.raw h3{margin-top:12px}
@media print{
  body{font-size:10pt}
  main{max-width:none;padding:0}
  .grid2{display:block}
  .grid2>.card{position:static;margin-bottom:8px}
  .figs{display:block}
  figure{break-inside:avoid;page-break-inside:avoid;margin:0 0 8px 0}
  figure img{width:100%;max-width:100%}
  .cards{display:block}.card{break-inside:avoid;margin-bottom:8px}
  nav{display:none}
  details{display:none}
  section.raw{break-before:page}
}
"""


def _data_uri(path: Path) -> str | None:
    import base64

    p = Path(path)
    if not p.is_file():
        return None
    return "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode("ascii")


def _num(v, digits: int = 4, unit: str = "") -> str:
    if v is None:
        return "–"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return html.escape(str(v))
    if not math.isfinite(f):
        return "∞" if f > 0 else "–"
    return fmt(f, digits) + unit


def _pct(v, digits: int = 1) -> str:
    if v is None:
        return "–"
    return f"{100.0 * float(v):.{digits}f} %"


def _interval(iv, pct: bool = True) -> str:
    if not iv or len(iv) != 2 or iv[0] is None:
        return ""
    if pct:
        return f" <small>[{100 * iv[0]:.1f}–{100 * iv[1]:.1f} %]</small>"
    return f" <small>[{_num(iv[0])}, {_num(iv[1])}]</small>"


def _band_label(b: dict) -> str:
    unit = "µrad" if b.get("kind", "slope") == "slope" else "cycles/D"
    return f"{b['lo']:g}–{b['hi']:g} {unit}"


def _at(p) -> str:
    if not p or len(p) != 2:
        return ""
    return f" <small>at x {float(p[0]):.1f}, y {float(p[1]):.1f} mm</small>"


def _rate_html(k, n, iv=None, digits: int = 1) -> str:
    """"98.5 % <small>(197 of 200; 95 % CI 96.1–99.6 %)</small>": a share never without its count
    and interval."""
    from ..analysis.readout import rate

    r = rate(k, n, iv)
    if r["share"] is None:
        return f"– <small>(0 of {int(n)})</small>"
    lo, hi = r["interval"]
    return (f"{100 * r['share']:.{digits}f} % <small>({r['k']} of {r['n']}; 95 % CI "
            f"{100 * lo:.{digits}f}–{100 * hi:.{digits}f} %)</small>")


def _ref(ref) -> str:
    return f"<small>{html.escape(str(ref))} reference</small>"


def band_rows(bd: dict, threshold: float, mc: dict | None, trad: dict | None, summary: dict | None = None,
              field_kind: str = "angle") -> tuple[list, bool]:
    """(rows of (quantity, value html, bad?), unbounded?) of one band's results table. Every PV
    is shown with the reference it was taken on; every rate with its count and interval."""
    from ..analysis.readout import field_text

    st = bd.get("stats", {})
    sides = bd.get("sides", {})
    up, lo = sides.get("upper", {}), sides.get("lower", {})
    b = bd["band"]
    rows = []
    env = st.get("envelope")
    guaranteed = env == "guaranteed"
    env_txt = {"guaranteed": "guaranteed (every admissible error inside passes)",
               "paper": "paper (least squares, Eqs. 3–5; not a guarantee)"}.get(env, "paper (least squares, Eqs. 3–5; "
                                                                                   "not a guarantee)")
    rows.append(("envelope", env_txt, False))
    unbounded = bool(st.get("unbounded"))
    ref = st.get("reference") or "fixed"
    by_ref = (summary or {}).get("nominal_pv_by_reference") or {}
    if st.get("envelope_exists") is False:
        rows.append(("result", f"no envelope exists: the nominal system with its margins reaches "
                     f"{_num(st.get('smallest_threshold_waves'))} λ {_ref(ref)}, above W {fmt(threshold)} λ (the smallest "
                     "W with an envelope)", True))
    elif unbounded:
        rows.append(("result", "any error of this band passes", False))
        rows.append(("worst PV of the band, real rays", f"{_num(st.get('worst_pv_waves'))} λ {_ref(ref)} "
                     f"<small>(W {fmt(threshold)} λ)</small>", _over(st.get("worst_pv_waves"), threshold)))
    else:
        mean = st.get("width_mean_um", st.get("variation_mean_um"))
        rows.append(("mean width (upper − lower)", _num(mean) + " µm <small>(the room a surface has, averaged over "
                     "the footprint)</small>", False))
        rng = st.get("width_range_um", st.get("variation_pv_um"))
        if rng is not None:
            rows.append(("width range (max − min)", _num(rng) + " µm", False))
        rows.append(("loosest (widest)", _num(st.get("loosest_um")) + " µm" + _at(st.get("loosest_at_mm")), False))
        rows.append(("tightest (narrowest)", _num(st.get("tightest_um")) + " µm" + _at(st.get("tightest_at_mm")),
                     (st.get("tightest_um") or 0) < 0))
        sense = (summary or {}).get("surface_sense")
        if sense:
            rows.append(("as material", f"upper map: {html.escape(sense['upper'])}; lower map: "
                         f"{html.escape(sense['lower'])} <small>(+ sag along local z = "
                         f"{html.escape(sense['positive_sag'].split(' (')[0])})</small>", False))
    nominal = by_ref.get(ref) if guaranteed else (by_ref.get("fixed") or (summary or {}).get("nominal_pv_waves"))
    if nominal:
        rows.append(("nominal max PV", f"{_num(nominal.get('max'))} λ {_ref(ref if guaranteed else 'fixed')}"
                     + (f" <small>at field {html.escape(field_text(nominal.get('worst_field'), field_kind))}</small>"
                        if nominal.get("worst_field") else ""), False))
    if guaranteed:
        rows += _guaranteed_rows(bd, threshold, field_kind)
    if not guaranteed and b.get("kind", "slope") == "slope":
        s8 = [up.get("slope_rms_eq8_urad"), lo.get("slope_rms_eq8_urad")]
        bad = any(w.split(": ", 1)[-1].startswith("SlopeRMS") for w in bd.get("warnings", []))
        rows.append(("SlopeRMS Eq. 8 (upper / lower)", f"{_num(s8[0])} / {_num(s8[1])} µrad "
                     f"<small>(band {b['lo']:g}–{b['hi']:g})</small>", bad))
    if not guaranteed:
        rows.append(("SlopeRMS Eq. 6, map grid", f"{_num(up.get('slope_rms_eq6_urad'))} / "
                     f"{_num(lo.get('slope_rms_eq6_urad'))} µrad", False))
    fu, fl = up.get("forward_max_pv_waves"), lo.get("forward_max_pv_waves")
    if fu is not None or fl is not None:
        worst_f = _forward_worst_field(bd)
        rows.append(("forward max PV (upper / lower)", f"{_num(fu)} / {_num(fl)} λ <small>to chief (each surface "
                     f"traced the normal way), against W {fmt(threshold)} λ"
                     + (f"; worst at field {html.escape(field_text(worst_f, field_kind))}" if worst_f else "")
                     + "</small>", _over(fu, threshold) or _over(fl, threshold)))
    if not unbounded and not guaranteed:
        if st.get("envelope_worst_pv_waves") is not None:
            w = st["envelope_worst_pv_waves"]
            note = (" <small>fixed reference (first order); above W: not a guarantee</small>" if w > threshold else
                    " <small>fixed reference (first order)</small>")
            rows.append(("envelope worst case", f"{_num(w)} λ{note}", w > threshold))
    if mc:
        rows += _montecarlo_rows(mc)
    s90 = (mc or {}).get("traditional_sigma_90_um") if mc else None
    if s90 is None and trad:
        s90 = trad.get("sigma_90_um")
    if s90 is not None:
        iv = (mc or {}).get("traditional_sigma_90_interval_um") or (trad or {}).get("sigma_90_interval_um")
        rows.append(("traditional σ90", f"{_num(s90)} µm RMS{_interval(iv, pct=False)}", False))
    if guaranteed:
        rows.append(("time", f"{_num(bd.get('seconds'), 3)} s", False))
        return rows, unbounded
    conv = [up.get("converged"), lo.get("converged")]
    its = [up.get("iterations"), lo.get("iterations")]
    rows.append(("converged (upper / lower)", " / ".join("yes" if c else "no" for c in conv)
                 + f" <small>({its[0]} / {its[1]} iterations, {_num(bd.get('seconds'), 3)} s)</small>",
                 not all(conv)))
    return rows, unbounded


def _forward_worst_field(bd: dict):
    rows = [r for r in bd.get("forward_check") or [] if isinstance(r, dict)]
    fin = [r for r in rows if r.get("pv_waves") is not None and math.isfinite(float(r["pv_waves"]))]
    if not fin:
        return None
    r = max(fin, key=lambda r: float(r["pv_waves"]))
    return [r.get("field_x"), r.get("field_y")]


def _montecarlo_rows(mc: dict) -> list:
    """The Monte Carlo of a band: for the band sampler acceptance, escape and process yield side
    by side, each with its count and Wilson interval; for the stress sampler the yield with its
    count, interval and reference."""
    rows = []
    ref = html.escape(str(mc.get("reference", "")))
    n = int(mc.get("trials") or 0)
    smp = mc.get("sampler")
    if mc.get("acceptance_rate") is not None or mc.get("accepted_trials") is not None:
        n_acc = int(mc.get("accepted_trials", round((mc.get("acceptance_rate") or 0) * n)))
        k_esc = int(mc.get("escaped_trials", round((mc.get("escape_rate") or 0) * n_acc)))
        k_all = int(round(float(mc.get("process_yield") or 0.0) * n)) if mc.get("process_yield") is not None else None
        rows.append(("Monte Carlo: accepted", _rate_html(n_acc, n, mc.get("acceptance_rate_interval"))
                     + " <small>inside the envelope at every check point</small>", False))
        few = 0 < n_acc < 30
        rows.append(("Monte Carlo: escape", _rate_html(k_esc, n_acc, mc.get("escape_rate_interval"), 2)
                     + f" <small>accepted trials with PV &gt; W, {ref} reference"
                     + ("; few accepted trials: read the interval" if few else "") + "</small>",
                     k_esc > 0 or n_acc == 0))
        if k_all is not None:
            rows.append(("Monte Carlo: process yield", _rate_html(k_all, n, mc.get("process_yield_interval"))
                         + " <small>every drawn error, without the specification</small>", False))
    else:
        y = mc.get("yield_trials")
        k = mc.get("passing_trials", None if y is None else round(float(y) * n))
        low = y is not None and float(y) < 0.9
        rows.append(("Monte Carlo yield", (_rate_html(k, n, mc.get("yield_trials_interval")) if k is not None else "–")
                     + f" <small>worst field PV ≤ W, {ref} reference"
                     + ("; below the paper's 90 %" if low else "") + "</small>", low))
    if smp is not None:
        rows.append(("sampler", html.escape(str(smp.get("method", smp) if isinstance(smp, dict) else smp)), False))
    return rows


def _guaranteed_rows(bd: dict, threshold: float, field_kind: str = "angle") -> list:
    """The rows only a guaranteed band has: what was admissible, its certified and real-ray worst
    cases (on the class's reference, with the worst field), and what the envelope is compared with
    (the class alone, S*, t0)."""
    from ..analysis.readout import field_text

    st = bd.get("stats", {})
    cls = bd.get("error_class") or {}
    ref = st.get("reference") or "fixed"
    rows = []
    words = cls.get("words") or {}
    if words.get("summary"):
        what = html.escape(str(words["summary"]))
    else:                                   # a band file of an earlier version
        cap = cls.get("cap_value")
        what = (f"SlopeRMS ≤ {_num(cap * 1e6 if cap is not None else None)} µrad" if cls.get("cap") == "slope"
                else "the band's terms, no cap")
    rows.append(("admissible errors", f"{what} <small>(alignment {html.escape(str(st.get('alignment')))}, "
                 f"PV on the {html.escape(str(ref))} reference)</small>", False))
    if words.get("definition"):
        rows.append(("class definition", f"<small>{html.escape(str(words['definition']))}</small>", False))
    wf = st.get("worst_pv_field")
    at = f"; worst field {html.escape(field_text(wf, field_kind))}" if wf else ""
    cert = st.get("worst_pv_certified_waves")
    if not st.get("unbounded") and st.get("envelope_exists") is not False:
        how = (f"certified ≤ {_num(cert)} λ: first order plus the margins, every check ray"
               if cert is not None else f"certified first order ≤ {_num(st.get('worst_pv_first_order_waves'))} λ")
        rows.append(("worst PV inside the envelope", f"{_num(st.get('worst_pv_waves'))} λ {_ref(ref)} <small>(real "
                     f"rays, the adversarial search; {how}{at})</small>", _over(st.get("worst_pv_waves"), threshold)))
    elif st.get("unbounded") and wf:
        rows.append(("worst field", html.escape(field_text(wf, field_kind)), False))
    rows.append(("worst PV of the band alone", f"{_num(st.get('class_worst_pv_waves'))} λ {_ref(ref)} <small>(no "
                 "envelope; first order plus margins)</small>", False))
    if st.get("slope_star_urad") is not None:
        rows.append(("S* (any error passes below)", f"{_num(st.get('slope_star_urad'))} µrad", False))
    if st.get("scale_sigma") is not None:
        rows.append(("scale σ", f"{_num(st.get('scale_sigma'))} <small>(the certified envelope against the "
                     "pointwise one)</small>", False))
    tp = st.get("threshold_prime_waves")
    if tp is not None and cert is None:
        rows.append(("W′ of the envelope", f"{_num(tp)} λ {_ref(ref)}", False))
    elif tp is not None and float(tp) < threshold:
        rows.append(("certificate's target", f"{_num(tp)} λ <small>(W lowered by the real-ray loop)</small>", True))
    rows.append(("constant tolerance t0", f"± {_num(st.get('constant_tolerance_t0_um'))} µm <small>(no point of "
                 "the map is tighter)</small>", False))
    if st.get("margin_max_waves") is not None:
        rows.append(("largest margin beyond first order", f"{_num(st.get('margin_max_waves'))} λ <small>(up + down "
                     "at the worst check ray: what real rays may add for the class's steepest local slope)</small>",
                     False))
    elif st.get("margin_waves") is not None:
        rows.append(("margin for the real-ray check", f"{_num(st.get('margin_waves'))} λ <small>(W − W′, reserved "
                     "for what first order leaves out)</small>", False))
    return rows


def _band_unit_text(inp: dict, kind: str) -> str:
    """What a band's LO:HI reads in, for the header: the class of a guaranteed run, Eq. 8 for a
    paper run's slope bands."""
    if inp.get("envelope") == "guaranteed" and inp.get("class"):
        unit = {"slope-rms": "SlopeRMS µrad, uniform over the footprint", "slope-max": "max slope µrad",
                "height-rms": "band RMS height nm"}.get(str(inp["class"]), str(inp["class"]))
        return f", {unit}"
    return ", SlopeRMS Eq. 8" if kind == "slope" else ", cycles per footprint diameter"


def _over(v, limit) -> bool:
    try:
        return v is not None and float(v) > float(limit)
    except (TypeError, ValueError):
        return False


def _card(bd: dict, threshold: float, mc: dict | None, trad: dict | None, anchor: str, summary: dict | None = None,
          field_kind: str = "angle") -> str:
    esc = html.escape
    rows, unbounded = band_rows(bd, threshold, mc, trad, summary, field_kind)
    trusted = bd.get("stats", {}).get("trusted", not bd.get("warnings"))
    badge = '<span class="badge ok">solved within its bounds</span>' if trusted else '<span class="badge bad">NOT TRUSTED</span>'
    if unbounded:
        badge += '<span class="badge info">unbounded</span>'
    out = [f'<div class="card{"" if trusted else " bad"}"><h3><a href="#{anchor}">Band {esc(_band_label(bd["band"]))}'
           f'</a>{badge}</h3>']
    if unbounded:
        out.append(f'<div class="pass">Any error of this band passes: worst PV {_num(bd["stats"].get("worst_pv_waves"))} λ '
                   f'≤ W {fmt(threshold)} λ ({esc(str(bd["stats"].get("reference") or "fixed"))} reference)</div>')
    out.append('<table class="kv">')
    for k, v, bad in rows:
        out.append(f'<tr><td class="k">{esc(k)}</td><td class="v{" bad" if bad else ""}">{v}</td></tr>')
    out.append("</table></div>")
    return "".join(out)


def _figure(path, caption: str, wide: bool = False) -> str:
    esc = html.escape
    if path is None:
        return ""
    uri = _data_uri(Path(path))
    cls = ' class="wide"' if wide else ""
    if uri is None:
        return f"<figure{cls}><p><em>figure not found: {esc(str(path))}</em></p><figcaption>{esc(caption)}</figcaption></figure>"
    return (f'<figure{cls}><img src="{uri}" alt="{esc(caption, quote=True)}">'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


def run_report(run_dir, summary: dict, figures: dict, montecarlo: dict | None = None, notes=(),
               filename: str = "report.html") -> Path:
    """Write ``run_dir/report.html``: the page of an analysis run an engineer sends on.

    One self-contained file (inline CSS, every figure embedded as a PNG data URI, no script, no
    external link), so it opens offline and survives being mailed. At the top: the system,
    surface, W, bands and one results table per band (:func:`band_rows`), with a warning line
    for every band whose result breaks its own bounds (its ``warnings``); then the figures next
    to their numbers; the raw inputs and provenance collapsed at the bottom.

    Parameters
    ----------
    summary : dict
        ``summary.yaml`` of the run.
    figures : dict
        ``layout``, ``footprint``, ``field_map``, ``sweep``, ``traditional``: PNG paths (any may
        be missing); ``bands``: ``{band key: {"maps", "forward", "zernike", "mc", "mc_vs_traditional"}}``.
    montecarlo : dict, optional
        ``montecarlo.yaml`` of the run.
    notes : sequence of str
        Shown under the facts (e.g. why a figure could not be drawn).

    Returns
    -------
    Path
    """
    from ..analysis.bands import Band

    esc = html.escape
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    inp = summary.get("inputs", {})
    W = float(inp.get("threshold_waves", math.nan))
    mc_by_key = {}
    trad = None
    if montecarlo:
        for m in montecarlo.get("bands", []):
            if not m.get("earlier"):
                mc_by_key[m.get("key")] = m
        trad = montecarlo.get("traditional")
    bands = summary.get("bands", [])
    keys = [Band.from_dict(bd["band"]).key for bd in bands]
    name = inp.get("system") or Path(str(inp.get("source") or "system")).stem or "system"
    label = inp.get("surface_label") or ""
    title = f"{name} — surface {inp.get('surface')}{' (' + label + ')' if label else ''}: tolerance bands"
    kind = inp.get("band_kind", "slope")
    fkind = summary.get("field_type") or "angle"
    band_list = ", ".join(_band_label(bd["band"]) for bd in bands)
    guaranteed = inp.get("envelope") == "guaranteed"
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             '<meta name="viewport" content="width=device-width, initial-scale=1">',
             f"<title>{esc(title)}</title>", f"<style>{_CSS}</style>", "</head>", "<body>", "<main>",
             f"<h1>{esc(title)}</h1>",
             '<p class="facts">How far the analyzed surface may deviate upwards (upper) and downwards (lower) '
             'from its nominal shape, per band of errors, while every field keeps its wavefront PV within W; the '
             'width is upper − lower, the room a fabricated surface has at each point.'
             + (' <b>Guaranteed envelope</b>: every error of the band that lies between the maps at every point of '
                'the footprint keeps every field within W (alignment ' + esc(str(inp.get("alignment"))) + ': '
                'compare the measured surface less what the assembly sets; the conditions are under each band).'
                if guaranteed else
                ' <b>Paper envelope</b> (Eqs. 3–5, least squares): to first order upper − lower is the piston '
                'λW/|g| in every band, and a surface between the maps can exceed W (see "envelope worst case").')
             + '</p>']
    from ..analysis.readout import field_text, map_group_sentences, sense_sentence

    by_ref = summary.get("nominal_pv_by_reference") or {}
    nominal = by_ref.get("fixed") or summary.get("nominal_pv_waves", {})
    refs = sorted({str(bd.get("stats", {}).get("reference")) for bd in bands if bd.get("stats", {}).get("reference")})
    nom_txt = f'nominal max PV {_num(nominal.get("max"))} λ on the fixed reference (to chief)'
    if nominal.get("worst_field"):
        nom_txt += f' at field {esc(field_text(nominal["worst_field"], fkind))}'
    for r in refs:
        if r != "fixed" and r in by_ref:
            nom_txt += (f', {_num(by_ref[r]["max"])} λ on the {esc(r)} reference (the bands\' reference'
                        + (f', at field {esc(field_text(by_ref[r]["worst_field"], fkind))}'
                           if by_ref[r].get("worst_field") else "") + ")")
    parts.append(f'<p class="facts"><b>W = {fmt(W)} λ PV</b> at λ = {fmt(inp.get("wavelength_um"), 4)} µm · '
                 f'{nom_txt} · <b>bands</b> ({esc(kind)}'
                 f'{_band_unit_text(inp, kind)}): {esc(band_list)}</p>')
    nf = inp.get("n_fields")
    parts.append(f'<p class="facts">{nf} field{"" if nf == 1 else "s"} ({esc(str(inp.get("fields")))}) × '
                 f'{inp.get("rays_per_field")} rays ({esc(str(inp.get("pupil")))}) · basis {esc(str(inp.get("basis")))} '
                 f'({inp.get("terms")} terms) · '
                 + (f'guaranteed envelope, alignment {esc(str(inp.get("alignment")))}'
                    if guaranteed else
                    f'{esc(str(inp.get("formulation")))} / {esc(str(inp.get("solver")))} · '
                    f'method {esc(str(inp.get("method")))}')
                 + f' · source {esc(str(inp.get("source")))}</p>')
    sense = summary.get("surface_sense")
    if sense:
        parts.append(f'<div class="sense"><b>Sign as material:</b> {esc(sense_sentence(sense))}. The upper map is '
                     f'{esc(sense["upper"])}, the lower map {esc(sense["lower"])} (sketch under "System").</div>')
    for line in map_group_sentences(bands):
        parts.append(f'<div class="note"><b>Identical maps:</b> {esc(line)}.</div>')
    for n in notes:
        parts.append(f'<div class="note">{esc(str(n))}</div>')
    for bd in bands:
        ws = bd.get("warnings") or []
        if ws:
            parts.append(f'<div class="warn"><b>Band {esc(_band_label(bd["band"]))} is not to be trusted:</b><ul>'
                         + "".join(f"<li>{esc(w)}</li>" for w in ws) + "</ul></div>")
    parts.append('<div class="cards">')
    for bd, key in zip(bands, keys):
        parts.append(_card(bd, W, mc_by_key.get(key), trad, f"band-{key}", summary, fkind))
    parts.append("</div>")
    nav = ['<a href="#system">system and footprint</a>'] + [
        f'<a href="#band-{k}">band {esc(_band_label(bd["band"]))}</a>' for bd, k in zip(bands, keys)]
    if figures.get("sweep"):
        nav.append('<a href="#sweep">sweep</a>')
    nav.append('<a href="#raw">inputs and provenance</a>')
    parts.append("<nav>" + "".join(nav) + "</nav>")

    # --- the system --------------------------------------------------------------------------
    parts.append('<h2 id="system">System, analyzed surface and beam footprint</h2><div class="figs">')
    parts.append(_figure(figures.get("layout"), "YZ layout; the analyzed surface is highlighted"))
    parts.append(_figure(figures.get("footprint"), "Beam outline of every field on the analyzed surface, its clear "
                         "aperture, and the map grid points on the footprint"))
    parts.append(_figure(figures.get("field_map"), "Nominal wavefront: RMS over the field of view (PV to chief)"))
    parts.append(_figure(figures.get("sense"), "The analyzed surface's local frame: where the light comes from, the "
                         "material side, and what a + and a − sag change (toward the upper and the lower map) mean "
                         "as material" + (f" — {sense_sentence(sense)}" if sense else "")))
    parts.append("</div>")

    # --- per band ----------------------------------------------------------------------------
    bfigs = figures.get("bands", {})
    from ..analysis.readout import conditions

    for bd, key in zip(bands, keys):
        f = bfigs.get(key, {})
        st = bd.get("stats", {})
        parts.append(f'<h2 id="band-{key}">Band {esc(_band_label(bd["band"]))}</h2>')
        parts.append("<h3>What this result holds under</h3><table class=\"cond\">")
        parts += [f'<tr><td class="k">{esc(k)}</td><td>{esc(v)}</td></tr>' for k, v in conditions(summary, bd)]
        parts.append("</table>")
        parts.append('<div class="grid2">')
        parts.append(_card(bd, W, mc_by_key.get(key), trad, f"band-{key}", summary, fkind))
        parts.append('<div class="figs">')
        if st.get("unbounded"):
            parts.append(f'<div class="pass">Any error of this band passes (worst PV {_num(st.get("worst_pv_waves"))} λ '
                         f'≤ W {fmt(W)} λ, {esc(str(st.get("reference") or "fixed"))} reference): there is no envelope '
                         'to draw.</div>')
        elif st.get("envelope_exists") is False:
            parts.append('<div class="warn">No envelope exists for this band: the nominal system alone is above W.</div>')
        else:
            parts.append(_figure(f.get("maps"), "Upper and lower permissible surfaces and their width (upper − lower); "
                                 "right: the same less their mean, on one symmetric scale"
                                 + (f" — {sense_sentence(sense)}" if sense else ""), wide=True))
        fwd_cap = ("Forward check: per field the worst error of the band found inside the envelope, traced with real "
                   f"rays (PV on the {st.get('reference') or 'fixed'} reference), against W" if st.get("envelope") ==
                   "guaranteed" else "Forward check: PV to chief per field of each band surface, traced the normal "
                   "way, against W")
        parts.append(_figure(f.get("forward"), fwd_cap))
        parts.append(_figure(f.get("zernike"), "Zernike content of the upper and lower surfaces"))
        parts.append(_figure(f.get("mc"), "Monte Carlo: worst-field PV histogram and CDF against W (rates with their "
                             "counts and 95 % intervals)"))
        parts.append(_figure(f.get("mc_vs_traditional"), "Monte Carlo: this band against the traditional tolerance"))
        parts.append("</div></div>")
    if figures.get("sweep") or figures.get("traditional"):
        parts.append('<h2 id="sweep">Across the bands</h2><div class="figs">')
        parts.append(_figure(figures.get("sweep"), "Envelope width against the band (shaded: unbounded bands, which "
                             "have no map)"))
        parts.append(_figure(figures.get("traditional"), "Traditional irregularity tolerance at σ90: Monte Carlo PV"))
        parts.append("</div>")

    # --- inputs and provenance (printed: a shop needs them for traceability) ------------------
    parts.append('<section class="raw" id="raw"><h2>Inputs and provenance</h2>')
    for head, d in (("Inputs", inp), ("Provenance", summary.get("provenance", {})),
                    ("Footprint (basis normalization)", summary.get("footprint", {}))):
        rows = _flatten(d)
        parts.append(f"<h3>{esc(head)}</h3><table class=\"raw\">")
        parts += [f'<tr><td>{esc(k)}</td><td class="m">{esc(v)}</td></tr>' for k, v in rows]
        parts.append("</table>")
    if montecarlo:
        parts.append("<h3>Monte Carlo settings</h3><table class=\"raw\">")
        parts += [f'<tr><td>{esc(k)}</td><td class="m">{esc(v)}</td></tr>'
                  for k, v in _flatten({k: montecarlo.get(k) for k in ("settings", "reference", "threshold_waves",
                                                                       "fields", "rays_per_field", "ray_set",
                                                                       "analysis_inputs_hash", "created")})]
        parts.append("</table>")
    parts.append("</section>")
    parts.append('<details id="all"><summary>Every number of summary.yaml (flattened)</summary>')
    parts.append("<table class=\"raw\">")
    parts += [f'<tr><td>{esc(k)}</td><td class="m">{esc(v)}</td></tr>' for k, v in _flatten(summary)]
    parts.append("</table></details>")
    prov = summary.get("provenance", {})
    parts.append(f'<footer>surfvar {esc(str(prov.get("surfvar", "")))} · inputs hash {esc(str(prov.get("inputs_hash", "")))}'
                 f' · created {esc(str(prov.get("created", "")))} · files beside this page: summary.yaml, maps/, '
                 "forward/, sweep.csv, figures/</footer>")
    parts += ["</main>", "</body>", "</html>", ""]
    text = "\n".join(parts)
    from ..native import atomic_write

    return atomic_write(run_dir / filename, lambda fh: fh.write(text.encode("utf-8")), binary=True)

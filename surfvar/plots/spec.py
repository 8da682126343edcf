"""``spec_sheet``: the specification sheet of a run — what a shop needs to make and accept the
analysed surface — as ``RUN_DIR/spec.html`` (one file, figure embedded, printable on A4) and
``RUN_DIR/spec.md``, with its figure ``figures/spec_frame.png``.

Contents, per docs/checking.md: the surface and its local frame (axes, vertex, aperture offset,
the beam footprint over the clear aperture); the sign as material (which way a positive map
value moves the surface, from the local frame and where the light comes from); each band's class
and its value; the files of ``surfvar export`` to compare against; how to evaluate a measured map
step by step; and, for comparison, the ISO 10110-5 callout the constant tolerance t₀ and the
traditional σ₉₀ imply.
"""
from __future__ import annotations

import base64
import datetime as _dt
import html
import math
from pathlib import Path

import numpy as np

from .common import fmt, new_figure, save_png

__all__ = ["spec_sheet", "spec_content", "iso_callout", "export_file_names", "TEST_WAVELENGTH_UM"]

TEST_WAVELENGTH_UM = 0.6328      # HeNe: the interferometer wavelength the ISO callout is quoted at


def export_file_names(system_name: str, surface: int, key: str, fmt_ext: str = "DAT", worst_fields=()) -> list[str]:
    """The file names ``surfvar export`` writes for a band: ``<system>_s<K>_<band key>_<map>.<ext>``
    with map ``upper``, ``lower`` and ``worst_f<i>`` (1-based field)."""
    from ..analysis.rundir import safe_name

    stem = f"{safe_name(system_name)}_s{int(surface)}_{key}"
    return [f"{stem}_{m}.{fmt_ext}" for m in ("upper", "lower", *[f"worst_f{i}" for i in worst_fields])]


def iso_callout(t0_um: float, sigma90_um: float | None, test_wavelength_um: float = TEST_WAVELENGTH_UM) -> dict:
    """The ISO 10110-5 form callout ``3/ A(B) RMSi< D; λ = …`` a constant tolerance ±t₀ implies:
    any surface within ±t₀ of the nominal (piston and tilt free) passes, and a sagitta error of PV A
    plus an irregularity of PV B stay within ±t₀ when A + B ≤ 2t₀ — split evenly, A = B = t₀. D is
    the traditional 90 %-yield irregularity RMS σ₉₀ of the Monte Carlo, when it was run. Values in
    nm (ISO 10110-5:2015's preferred unit) and in fringes (λ/2 of sag) at the test wavelength."""
    lam_nm = test_wavelength_um * 1e3
    a_nm = t0_um * 1e3
    fr = a_nm / (lam_nm / 2)
    rms = None if sigma90_um is None else sigma90_um * 1e3
    nm = f"3/ {a_nm:.3g}({a_nm:.3g})" + (f" RMSi< {rms:.3g}" if rms is not None else "") + f"; λ = {lam_nm:g} nm (values in nm)"
    fringes = (f"3/ {fr:.2g}({fr:.2g})" + (f" RMSi< {rms / (lam_nm / 2):.2g}" if rms is not None else "")
               + f"; λ = {lam_nm:g} nm (values in fringes)")
    return {"nm": nm, "fringes": fringes, "A_nm": a_nm, "B_nm": a_nm, "rmsi_nm": rms, "test_wavelength_nm": lam_nm}


def _clean(v: float, scale: float) -> float:
    """``v`` with rounding noise below 1e-9 of ``scale`` set to 0 (a centre on the symmetry plane)."""
    return 0.0 if abs(v) < 1e-9 * abs(scale) else float(v)


def _material(setup, surface) -> dict:
    """Where the light comes from in the local frame and what a positive sag change does."""
    h = setup.ev0.rec[setup.k]
    dz_in = float(np.mean(h["n_in"]))
    dz_out = float(np.mean(h["n"]))
    light_from = "−z" if dz_in > 0 else "+z"
    if surface.mirror:
        # a front-surface mirror: the substrate lies behind the reflecting face, away from the light
        material_side = "+z" if dz_in > 0 else "−z"
        what = "front-surface mirror: the substrate is on the side away from the light"
    else:
        n_in, n_out = float(h["index_in"]), float(h["index_out"])
        glass_after = n_out > n_in
        ahead = "+z" if dz_out > 0 else "−z"
        behind = "−z" if dz_in > 0 else "+z"
        material_side = ahead if glass_after else behind
        what = f"refracting surface: the denser medium (n = {max(n_in, n_out):.4g}) is on the {material_side} side"
    positive = "less material (the surface sinks into the substrate)" if material_side == "+z" else \
        "more material (the surface rises toward the light)"
    rise_map = "lower" if material_side == "+z" else "upper"
    sink_map = "upper" if rise_map == "lower" else "lower"
    return {"light_from": light_from, "material_side": material_side, "what": what, "positive_sag_means": positive,
            "rise_map": rise_map, "sink_map": sink_map, "incident_dz": dz_in}


def spec_content(run_dir, band: str | None = None, test_wavelength_um: float = TEST_WAVELENGTH_UM) -> dict:
    """Everything the sheet states, as plain data (the HTML and Markdown renderings read it)."""
    import yaml

    from ..analysis.bands import Band, parse_band
    from ..analysis.engine import footprint_grid, prepare
    from ..analysis.montecarlo.store import load_run
    from ..analysis.rundir import RunDir
    from .footprint import surface_clear_aperture

    run = Path(run_dir)
    rd = RunDir(run)
    summary, system = load_run(run)
    inp = summary["inputs"]
    k = int(inp["surface"])
    s = system.surfaces[k]
    setup = prepare(system, k, inp["fields"], inp["pupil"], inp.get("wavelength_um"))
    X, Y, mask = footprint_grid(setup)
    fp = setup.footprint
    shape = s.shape.to_dict()
    fr = system.frames[k]
    mc = None
    if rd.montecarlo_yaml.is_file():
        try:
            mc = yaml.safe_load(rd.montecarlo_yaml.read_text(encoding="utf-8"))
        except yaml.YAMLError:
            mc = None
    trad = (mc or {}).get("traditional") or {}
    s90 = (mc or {}).get("traditional_sigma_90_um") or trad.get("sigma_90_um")
    kind = inp.get("band_kind", "slope")
    want = None if band is None else parse_band(band, kind)
    bands = []
    name = inp.get("system") or system.name or "system"
    for bd in summary.get("bands", []):
        b = Band.from_dict({"kind": kind, **bd["band"]})
        if want is not None and b.key != want.key and (b.lo, b.hi) != (want.lo, want.hi):
            continue
        st = bd.get("stats", {})
        ec = bd.get("error_class") or {}
        unit = {"urad": "µrad", "nm": "nm"}.get(str((bd.get("error_class") or {}).get("unit")),
                                                "µrad" if b.kind == "slope" else "cycles/D")
        words = ec.get("words") or {}
        if words.get("summary"):
            cls = None                     # the class's own words (a guaranteed band) say all of it
        elif ec.get("cap") == "slope":
            cls = f"SlopeRMS ≤ {float(ec['cap_value']) * 1e6:.4g} µrad over the footprint"
        elif ec:
            cls = f"errors made of the terms of spatial frequency {b.lo:g}–{b.hi:g} cycles per footprint diameter"
        else:
            cls = "no admissible class (the paper's least-squares envelope)"
        al = ec.get("alignment") or inp.get("alignment") or "none"
        removed = {"piston-tilt": "piston and tilt removed", "piston": "piston removed",
                   "none": "nothing removed (piston counts)"}.get(al, al)
        t0 = st.get("constant_tolerance_t0_um")
        bands.append({
            "band": f"{b.lo:g}–{b.hi:g} {unit}", "key": b.key,
            "class": words["summary"] if cls is None else f"{cls}, {removed}", "alignment": al,
            "reference": ec.get("reference", "fixed"), "unbounded": bool(st.get("unbounded")),
            "slope_star_urad": st.get("slope_star_urad"), "t0_um": t0,
            "width_rms_um": st.get("variation_rms_um"), "loosest_um": st.get("loosest_um"),
            "tightest_um": st.get("tightest_um"), "worst_pv_waves": st.get("worst_pv_waves"),
            "files": {f: export_file_names(name, k, b.key, ext)
                      for f, ext in (("grid-sag", "DAT"), ("codev-int", "int"), ("csv", "csv"))},
            "iso": iso_callout(t0, s90, test_wavelength_um) if t0 is not None else None,
        })
    if want is not None and not bands:
        from ..errors import InputError

        raise InputError(f"{run}: band {band!r} is not in the run")
    ap = surface_clear_aperture(s)
    return {
        "run": str(run), "system": name, "surface": k, "label": inp.get("surface_label") or s.label or "",
        "threshold_waves": float(inp["threshold_waves"]), "wavelength_um": float(inp.get("wavelength_um") or setup.wavelength_um),
        "fields": inp["fields"], "pupil": inp["pupil"], "n_fields": setup.F, "shape": shape, "mirror": bool(s.mirror),
        "radius_mm": (1.0 / s.shape.base_curvature) if s.shape.base_curvature else math.inf,
        "frame_origin_mm": [float(v) for v in fr.origin], "frame_axes": np.asarray(fr.rotation).T.tolist(),
        "clear_aperture": ap, "footprint": {"cx": _clean(fp.cx, fp.radius), "cy": _clean(fp.cy, fp.radius),
                                            "radius": fp.radius,
                                            "x": [float(X[mask].min()), float(X[mask].max())],
                                            "y": [float(Y[mask].min()), float(Y[mask].max())]},
        "material": _material(setup, s), "bands": bands, "sigma90_um": s90,
        "test_wavelength_um": test_wavelength_um, "grid": (X, Y, mask),
        "created": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }


def _aperture(ap):
    from matplotlib.patches import Circle, Ellipse, Rectangle

    kw = dict(fill=False, ec="k", lw=1.6, zorder=3)
    if ap[0] == "circle":
        return Circle((ap[1], ap[2]), ap[3], **kw)
    if ap[0] == "rectangle":
        return Rectangle((ap[1] - ap[3], ap[2] - ap[4]), 2 * ap[3], 2 * ap[4], **kw)
    return Ellipse((ap[1], ap[2]), 2 * ap[3], 2 * ap[4], **kw)


def _frame_figure(c: dict, path) -> Path:
    """The local frame: clear aperture, beam footprint (shaded), its enclosing circle and centre,
    the vertex and the local x, y axes; viewed from local +z."""
    from matplotlib.patches import Circle, FancyArrowPatch

    from .common import grid_image

    X, Y, mask = c["grid"]
    fp = c["footprint"]
    fig = new_figure(6.6, 6.0)
    ax = fig.add_subplot(1, 1, 1)
    grid_image(ax, X, Y, np.where(mask, 1.0, np.nan), cmap="Blues", vmin=0.0, vmax=3.5, zorder=0)
    pts = [np.array([[X[mask].min(), Y[mask].min()], [X[mask].max(), Y[mask].max()], [0.0, 0.0]])]
    for ap in c["clear_aperture"]:
        ax.add_patch(_aperture(ap))
        hx, hy = (ap[3], ap[3]) if ap[0] == "circle" else (ap[3], ap[4])
        pts.append(np.array([[ap[1] - hx, ap[2] - hy], [ap[1] + hx, ap[2] + hy]]))
    ax.add_patch(Circle((fp["cx"], fp["cy"]), fp["radius"], fill=False, ec="tab:red", ls="--", lw=1.0, zorder=3))
    allp = np.concatenate(pts)
    span = float(np.max(np.ptp(allp, axis=0)))
    L = 0.18 * span
    for d, lab in (((1, 0), "x"), ((0, 1), "y")):
        ax.add_patch(FancyArrowPatch((0, 0), (L * d[0], L * d[1]), arrowstyle="-|>", mutation_scale=14, lw=1.6,
                                     color="k", zorder=5))
        ax.text(L * d[0] * 1.12, L * d[1] * 1.12, lab, fontsize=11, ha="center", va="center", zorder=5)
    ax.plot([0], [0], "ko", ms=4, zorder=5)
    ax.annotate("vertex (0, 0)", (0, 0), (6, -12), textcoords="offset points", fontsize=8)
    ax.plot([fp["cx"]], [fp["cy"]], "+", color="tab:red", ms=10, mew=1.5, zorder=5)
    ax.annotate(f"footprint centre ({fmt(fp['cx'], 4)}, {fmt(fp['cy'], 4)}) mm", (fp["cx"], fp["cy"]), (6, 6),
                textcoords="offset points", fontsize=8, color="tab:red")
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.08 * span
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("local x (mm)")
    ax.set_ylabel("local y (mm)")
    ax.grid(True, lw=0.3, alpha=0.5)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Patch(color="#9ecae1", label="beam footprint (where the maps apply)"),
               Line2D([], [], color="tab:red", ls="--", label=f"enclosing circle, r = {fmt(fp['radius'], 4)} mm")]
    if c["clear_aperture"]:
        handles.insert(0, Line2D([], [], color="k", lw=1.6, label="clear aperture"))
    fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=7, frameon=False)
    ax.set_title(f"{c['system']} surface {c['surface']} {c['label']}: local frame, viewed from +z\n"
                 f"light arrives from the {c['material']['light_from']} side", fontsize=9)
    return save_png(fig, path)


def _rows(c: dict) -> list[tuple[str, str]]:
    m = c["material"]
    sh = c["shape"]
    ca = "; ".join(f"{a[0]} centre ({fmt(a[1], 4)}, {fmt(a[2], 4)}) mm, " +
                   (f"radius {fmt(a[3], 4)} mm" if a[0] == "circle" else f"half-widths {fmt(a[3], 4)} × {fmt(a[4], 4)} mm")
                   for a in c["clear_aperture"]) or "none stated"
    fp = c["footprint"]
    ax = c["frame_axes"]
    return [
        ("System, surface", f"{c['system']}, surface {c['surface']} {c['label']} "
                            f"({'mirror' if c['mirror'] else 'refracting surface'})"),
        ("Nominal shape", f"{sh.get('kind')}, vertex radius {fmt(c['radius_mm'], 6)} mm"
                          + (f", conic {fmt(sh.get('conic'), 6)}" if "conic" in sh else "")),
        ("Local frame", f"vertex at ({', '.join(fmt(v, 6) for v in c['frame_origin_mm'])}) mm global; local x, y, z "
                        f"axes along ({', '.join(fmt(v, 4) for v in ax[0])}), ({', '.join(fmt(v, 4) for v in ax[1])}), "
                        f"({', '.join(fmt(v, 4) for v in ax[2])}) global; sag along local +z"),
        ("Clear aperture", ca),
        ("Beam footprint", f"x {fmt(fp['x'][0], 4)} … {fmt(fp['x'][1], 4)} mm, y {fmt(fp['y'][0], 4)} … "
                           f"{fmt(fp['y'][1], 4)} mm; enclosing circle centre ({fmt(fp['cx'], 4)}, {fmt(fp['cy'], 4)}) mm "
                           f"(the aperture offset from the vertex), radius {fmt(fp['radius'], 4)} mm"),
        ("Sign as material", f"light arrives from the local {m['light_from']} side; {m['what']}, on the "
                             f"{m['material_side']} side. A positive map value (sag toward +z) means "
                             f"{m['positive_sag_means']}: the {m['rise_map']} map says how far the surface may rise "
                             f"(more material), the {m['sink_map']} map how far it may sink (less material)."),
        ("Wavefront requirement", f"every field's PV ≤ W = {c['threshold_waves']:g} λ at λ = {c['wavelength_um']:g} µm, "
                                  f"{c['n_fields']} fields ({c['fields']}), pupil {c['pupil']}"),
    ]


def _steps(c: dict, b: dict) -> list[str]:
    m = c["material"]
    return [
        f"Measure the surface over at least the beam footprint (figure), in its local frame: vertex at the origin, "
        f"x and y as drawn, heights as sag along local +z (a height measured toward the light is "
        f"{'−z' if m['light_from'] == '−z' else '+z'}: negate it if the instrument reports it the other way).",
        f"Remove {'piston and tilt' if b['alignment'] == 'piston-tilt' else 'piston' if b['alignment'] == 'piston' else 'nothing'} "
        "by a least-squares fit with uniform weight over the footprint only (not over the whole clear aperture).",
        f"Compare the residual point by point with the lower and upper maps ({b['files']['grid-sag'][1]}, "
        f"{b['files']['grid-sag'][0]}): it must lie between them everywhere on the footprint."
        if not b["unbounded"] else "The band is unbounded: no map to compare with; only the class value decides.",
        f"Check the class on the same residual: {b['class']}.",
        f"The definitive verdict: `surfvar check {c['run']} MEASURED --band {b['band'].split()[0].replace('–', ':')}` traces "
        "the measured surface with real rays (exit 0 pass, 4 fail, 2 for a map that does not fit the surface).",
    ]


def _md(c: dict, fig_rel: str) -> str:
    out = [f"# Specification: {c['system']} surface {c['surface']} {c['label']}", "",
           f"From run `{c['run']}`, written {c['created']} by `surfvar spec`.", "", f"![local frame]({fig_rel})", "",
           "| | |", "|---|---|"]
    out += [f"| {k} | {v} |" for k, v in _rows(c)]
    for b in c["bands"]:
        out += ["", f"## Band {b['band']}", "", f"**Class:** {b['class']}.", ""]
        if b["unbounded"]:
            out.append(f"Unbounded: any error of the class passes (largest SlopeRMS S* = {fmt(b['slope_star_urad'], 4)} µrad).")
        else:
            out.append(f"Envelope width RMS {fmt(b['width_rms_um'], 4)} µm, loosest {fmt(b['loosest_um'], 4)} µm, tightest "
                       f"{fmt(b['tightest_um'], 4)} µm; worst real-ray PV inside it {fmt(b['worst_pv_waves'], 4)} λ.")
        out += ["", "Files of `surfvar export` to compare against: " + ", ".join(
            f"`{n}`" for f in ("grid-sag", "codev-int", "csv") for n in b["files"][f][:2]) + " (and `…_worst_f<i>` the worst admissible error of field i).", "",
            "How to evaluate a measured map:", ""]
        out += [f"{i}. {t}" for i, t in enumerate(_steps(c, b), 1)]
        if b["iso"]:
            iso = b["iso"]
            out += ["", f"For comparison, the traditional ISO 10110-5 callout implied by the constant tolerance "
                        f"t₀ = {fmt(b['t0_um'], 4)} µm" + (f" and σ₉₀ = {fmt(c['sigma90_um'], 4)} µm" if c["sigma90_um"] else
                                                           " (no Monte Carlo σ₉₀ in the run: no RMSi)")
                    + f": `{iso['nm']}` — or `{iso['fringes']}`. It admits far less than the envelope: any surface "
                      "within ±t₀ passes, whatever its slope."]
    return "\n".join(out) + "\n"


_CSS = """
@page { size: A4; margin: 14mm; }
body { font-family: "DejaVu Sans", Arial, sans-serif; font-size: 10pt; color: #111; max-width: 182mm; margin: auto; }
h1 { font-size: 15pt; margin: 0 0 2mm 0; } h2 { font-size: 12pt; margin: 5mm 0 2mm 0; border-bottom: 1px solid #888; }
table { border-collapse: collapse; width: 100%; } td { border: 1px solid #bbb; padding: 1.2mm 2mm; vertical-align: top; }
td.k { width: 34mm; font-weight: bold; background: #f2f2f2; } code { font-size: 9pt; background: #f4f4f4; padding: 0 1mm; }
img { width: 120mm; display: block; margin: 2mm auto; } .small { color: #555; font-size: 8.5pt; }
.band { page-break-inside: avoid; } ol { margin: 1mm 0 1mm 5mm; padding-left: 4mm; } li { margin: 0.8mm 0; }
.iso { font-family: monospace; font-size: 10.5pt; background: #fff8e0; padding: 1mm 2mm; border: 1px solid #e0c060; }
"""


def _code(text: str) -> str:
    parts = text.split("`")
    return "".join(f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p) for i, p in enumerate(parts))


def _html(c: dict, png: bytes) -> str:
    img = base64.b64encode(png).decode("ascii")
    rows = "".join(f"<tr><td class='k'>{html.escape(k)}</td><td>{_code(v)}</td></tr>" for k, v in _rows(c))
    out = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>Specification: "
           f"{html.escape(c['system'])} surface {c['surface']}</title><style>{_CSS}</style></head><body>",
           f"<h1>Specification: {html.escape(c['system'])} surface {c['surface']} {html.escape(c['label'])}</h1>",
           f"<p class='small'>From run <code>{html.escape(c['run'])}</code>, written {c['created']} by "
           "<code>surfvar spec</code>.</p>",
           f"<img alt='local frame, footprint and clear aperture' src='data:image/png;base64,{img}'>",
           f"<table>{rows}</table>"]
    for b in c["bands"]:
        out.append(f"<div class='band'><h2>Band {html.escape(b['band'])}</h2><p><b>Class:</b> {html.escape(b['class'])}.</p>")
        if b["unbounded"]:
            out.append(f"<p>Unbounded: any error of the class passes (largest SlopeRMS S* = "
                       f"{fmt(b['slope_star_urad'], 4)} µrad).</p>")
        else:
            out.append(f"<p>Envelope width RMS {fmt(b['width_rms_um'], 4)} µm, loosest {fmt(b['loosest_um'], 4)} µm, "
                       f"tightest {fmt(b['tightest_um'], 4)} µm; worst real-ray PV inside it "
                       f"{fmt(b['worst_pv_waves'], 4)} λ.</p>")
        files = ", ".join(f"<code>{html.escape(n)}</code>" for f in ("grid-sag", "codev-int", "csv") for n in b["files"][f][:2])
        out.append(f"<p><b>Files of <code>surfvar export</code> to compare against:</b> {files} (and "
                   "<code>…_worst_f&lt;i&gt;</code>, the worst admissible error of field i).</p>")
        out.append("<p><b>How to evaluate a measured map:</b></p><ol>" + "".join(f"<li>{_code(t)}</li>" for t in _steps(c, b))
                   + "</ol>")
        if b["iso"]:
            iso = b["iso"]
            src = (f"t₀ = {fmt(b['t0_um'], 4)} µm" + (f" and σ₉₀ = {fmt(c['sigma90_um'], 4)} µm" if c["sigma90_um"]
                                                      else " (no Monte Carlo σ₉₀ in the run: no RMSi)"))
            out.append(f"<p><b>For comparison</b>, the traditional ISO 10110-5 callout implied by the constant tolerance "
                       f"{src}:</p><p class='iso'>{html.escape(iso['nm'])}<br>{html.escape(iso['fringes'])}</p>"
                       "<p class='small'>A and B split 2t₀ (so every surface it admits stays within ±t₀ of the "
                       "nominal, piston and tilt free); it admits far less than the envelope above.</p>")
        out.append("</div>")
    out.append("</body></html>")
    return "\n".join(out)


def spec_sheet(run_dir, band: str | None = None, test_wavelength_um: float = TEST_WAVELENGTH_UM) -> dict:
    """Write ``spec.html``, ``spec.md`` and ``figures/spec_frame.png`` into the run directory;
    returns ``{"html", "md", "figure", "content"}``."""
    from ..analysis.rundir import RunDir
    from ..native import atomic_write_text

    rd = RunDir(run_dir)
    c = spec_content(run_dir, band, test_wavelength_um)
    fig = _frame_figure(c, rd.figure("spec_frame"))
    h = atomic_write_text(rd.spec_html, _html(c, Path(fig).read_bytes()))
    md = atomic_write_text(rd.spec_md, _md(c, rd.relative(fig)))
    return {"html": h, "md": md, "figure": fig, "content": c}

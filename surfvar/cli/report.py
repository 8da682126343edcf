"""``surfvar report TARGET``: the figures and HTML page of a run directory, or a system's
figures; also the figure writers ``analyze`` and ``invert`` call after a run."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import typer

from .common import app, load_system


def _system_figures_of_run(run: Path, summary: dict, rd, figs: list, fig_map: dict, notes: list):
    """Layout (analyzed surface highlighted), beam footprint, nominal field map and the sketch of
    the surface's local frame (its sense as material) of a run's system; returns the nominal PV
    to chief per field (for the forward figures) or None. A summary written before the sense was
    recorded gets it computed here (``summary["surface_sense"]``)."""
    from .. import plots
    from ..analysis.engine import prepare
    from ..analysis.montecarlo.store import load_run
    from ..analysis.tolerance import footprint_grid
    from ..errors import SurfvarError
    from ..wavefront import trace

    inp = summary["inputs"]
    try:
        _, sysm = load_run(run)
    except SurfvarError as exc:
        notes.append(f"layout, footprint and nominal wavefront not drawn: {exc}")
        return None
    k = int(inp["surface"])
    name = inp.get("system") or Path(str(inp.get("source") or "system")).stem or "system"
    try:
        p = plots.layout_yz(sysm, rd.figure("layout"), highlight=k,
                            title=f"{name} — YZ layout, analyzed surface {k}")
        figs.append(("Layout", p))
        fig_map["layout"] = p
        setup = prepare(sysm, k, inp["fields"], inp["pupil"], inp.get("wavelength_um"))
        X, Y, mask = footprint_grid(setup)
        pg = setup.pupil
        fp = setup.footprint
        p = plots.beam_footprints(setup.x0, setup.y0, setup.field_of_ray, rd.figure("footprint"),
                                  rim=np.tile(pg.rim, setup.F), pupil_angle=np.tile(np.arctan2(pg.py, pg.px), setup.F),
                                  fields_xy=list(zip(setup.fields.x.tolist(), setup.fields.y.tolist())),
                                  field_kind=sysm.field_type, clear_aperture=plots.surface_clear_aperture(sysm.surfaces[k]),
                                  enclosing=(fp.cx, fp.cy, fp.radius), grid=(X, Y, mask),
                                  title=f"{name} — beam footprint on surface {k} {inp.get('surface_label') or ''}")
        figs.append(("Beam footprint", p))
        fig_map["footprint"] = p
        nom = trace(sysm, fields=setup.fields, pupil=setup.pupil, wavelength=setup.wavelength_um)
        if len(nom.results) > 1:
            p = plots.field_rms_map(nom, rd.figure("nominal_field_rms"), title=f"{name} — nominal")
        else:
            p = plots.wavefront_map(nom, rd.figure("nominal_field_rms"), title=f"{name} — nominal")
        figs.append(("Nominal wavefront over the field", p))
        fig_map["field_map"] = p
        if not summary.get("surface_sense"):
            from ..analysis.readout import surface_sense

            summary["surface_sense"] = surface_sense(setup)
        p = plots.surface_sense_sketch(summary["surface_sense"], rd.figure("sense"))
        figs.append(("Local frame and material side of the analyzed surface", p))
        fig_map["sense"] = p
        return [float(r.pv) for r in nom.results]
    except SurfvarError as exc:
        notes.append(f"some system figures not drawn: {exc}")
        return None


def report_run(run: Path, quiet: bool = False) -> list:
    """Write the figures of an analysis run directory and its report.html; returns the
    ``(title, path)`` pairs of the figures (printed unless ``quiet``)."""
    import yaml

    from .. import plots
    from ..analysis.bands import Band
    from ..analysis.rundir import RunDir

    rd = RunDir(run)
    summary = rd.read_summary()
    inp = summary["inputs"]
    threshold = float(inp["threshold_waves"])
    name = inp.get("system") or Path(str(inp.get("source") or "system")).stem or "system"
    figs: list = []
    notes: list = []
    fig_map: dict = {"bands": {}}
    nominal_pv = _system_figures_of_run(run, summary, rd, figs, fig_map, notes)
    sense = summary.get("surface_sense")
    by_ref = summary.get("nominal_pv_by_reference") or {}
    fp = summary.get("footprint") or {}
    n_fit = int(inp.get("terms", 37)) if str(inp.get("basis", "")).startswith("zernike") else 37
    for bd in summary.get("bands", []):
        b = Band.from_dict(bd["band"])
        key, fb = b.key, {}
        st = bd.get("stats", {})
        lab = f"{name} surface {inp['surface']}, band {b.lo:g}–{b.hi:g} {'µrad' if b.kind == 'slope' else 'cycles/D'}"
        csv = rd.map_csv(key)
        if csv.is_file() and not st.get("unbounded") and st.get("envelope_exists") is not False:
            fb["maps"] = plots.variation_maps(csv, rd.variation_figure(key), title=lab, piston_removed=True,
                                              sense=sense)
            figs.append((f"Variation maps {key}", fb["maps"]))
            if fp:
                fb["zernike"] = plots.zernike_bars(csv, rd.figure(f"zernike_{key}"), (fp["cx"], fp["cy"], fp["radius"]),
                                                   n_terms=min(n_fit, 100), title=lab)
                figs.append((f"Zernike coefficients {key}", fb["zernike"]))
        fwd = rd.forward_csv(key)
        if fwd.is_file() and fwd.read_text(encoding="utf-8").count("\n") > 1:
            if st.get("envelope") == "guaranteed":
                # the worst errors' PV is on the band's class reference; the nominal on the same one
                ref = st.get("reference") or "fixed"
                nom = (by_ref.get(ref) or {}).get("per_field") or (nominal_pv if ref == "fixed" else None)
                what = "worst error of each searched field, real rays"
            else:
                ref, nom = "chief", nominal_pv
                what = "band surfaces, traced the normal way"
            fb["forward"] = plots.forward_pv(fwd, rd.figure(f"forward_{key}"), threshold, nominal_pv=nom,
                                             title=f"{lab}: forward check ({what})", reference=ref)
            figs.append((f"Forward PV per field {key}", fb["forward"]))
        fig_map["bands"][key] = fb
    if rd.sweep.is_file() and len(summary.get("bands", [])) > 1:
        fig_map["sweep"] = plots.sweep_curve(rd.sweep, rd.sweep_figure)
        figs.append(("SlopeRMS vs width RMS", fig_map["sweep"]))
    # the Monte Carlo's own figures, drawn as `surfvar montecarlo` draws them (titles, threshold)
    mc_doc = None
    if rd.montecarlo_yaml.is_file():
        try:
            mc_doc = yaml.safe_load(rd.montecarlo_yaml.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            notes.append(f"{rd.montecarlo_yaml}: not readable YAML ({exc}); Monte Carlo results left out")
    if isinstance(mc_doc, dict):
        mine = (summary.get("provenance") or {}).get("inputs_hash")
        if mc_doc.get("analysis_inputs_hash") not in (None, mine):
            notes.append(f"{rd.montecarlo_yaml.name} was made for another analysis (inputs hash "
                         f"{mc_doc.get('analysis_inputs_hash')}, this run {mine}); its results are left out — run "
                         "`surfvar montecarlo` again")
            mc_doc = None
    if isinstance(mc_doc, dict):
        # only the bands this run's summary lists (montecarlo.yaml may keep earlier ones)
        keys_now = {Band.from_dict(bd["band"]).key
                    for bd in summary.get("bands", [])}
        mc_doc = dict(mc_doc, bands=[m for m in mc_doc.get("bands", []) if m.get("key") in keys_now])
        mc_figs = plots.montecarlo_figures(run, mc_doc)
        figs += mc_figs
        made = {Path(p) for _, p in mc_figs}
        for key, fb in fig_map["bands"].items():
            for slot, p in (("mc", rd.trials_figure(key)), ("mc_vs_traditional", rd.compare_figure(key))):
                if p in made:
                    fb[slot] = p
        if rd.trials_figure("traditional") in made:
            fig_map["traditional"] = rd.trials_figure("traditional")
    else:
        mc_doc = None
    page = plots.run_report(run, summary, fig_map, mc_doc, notes)
    # one run per folder: a figure of the schema this report did not draw belongs to another run
    drawn = {Path(p).resolve() for _, p in figs}
    for old in rd.schema_figures():
        if old.resolve() not in drawn:
            old.unlink(missing_ok=True)
    if not quiet:
        for title, p in figs:
            typer.echo(f"{title}: {p}")
        typer.echo(f"report: {page}")
    return figs


def report_invert(run: Path, quiet: bool = False) -> list:
    """Draw the maps of an ``invert`` run directory and print their paths (unless ``quiet``);
    returns ``(title, path)`` pairs."""
    from .. import plots

    import yaml

    from ..analysis.rundir import RunDir

    rd = RunDir(run)
    head = "Prescribed wavefront recovered on the surface"
    if rd.invert_yaml.is_file():
        try:
            inv = yaml.safe_load(rd.invert_yaml.read_text(encoding="utf-8")) or {}
        except yaml.YAMLError:
            inv = {}
        name = inv.get("system") or "system"
        label = f" ({inv['surface_label']})" if inv.get("surface_label") else ""
        if "disturbance_rms_waves" in inv:
            head = (f"{name} surface {inv.get('surface')}{label}: a {inv['disturbance_rms_waves']:.3g} λ RMS wavefront "
                    f"(Noll Z4–Z{inv.get('max_term')}, seed {inv.get('seed')}) recovered by the real-ray method and by "
                    "normal projection")
    figs = []
    for csv in sorted(run.glob("invert_maps*.csv")):
        surface = rd.invert_surface if csv.name == rd.invert_maps.name and rd.invert_surface.is_file() else None
        figs.append((csv.stem, plots.invert_maps(csv, rd.figure(csv.stem), title=head, surface_csv=surface)))
    if not quiet:
        for title, path in figs:
            typer.echo(f"{title}: {path}")
    return figs


def system_figures(sysm, out: Path, fields=None, pupil: str = "polar:45x45", field_index: int | None = None) -> list:
    """Layout, nominal wavefront map and per-field RMS map of a system (paper Figs. 9, 13)."""
    from .. import plots
    from ..wavefront import trace

    from ..analysis.rundir import safe_name

    name = safe_name(sysm.name)
    res = trace(sysm, fields=fields, pupil=pupil)
    figs = [("Layout (YZ section)", plots.layout_yz(sysm, out / f"{name}_layout.png"))]
    i = int(np.argmax([r.rms for r in res.results])) if field_index is None else field_index
    figs.append((f"Nominal wavefront, field {i}", plots.wavefront_map(res, out / f"{name}_wavefront.png", field_index=i)))
    if len(res.results) > 1:
        figs.append(("RMS wavefront over the field", plots.field_rms_map(res, out / f"{name}_field_rms.png")))
    return figs


@app.command("report")
def report_cmd(
    target: str = typer.Argument(..., help="A run directory written by analyze / invert / montecarlo, or a SYSTEM."),
    out: Optional[Path] = typer.Option(None, "-o", "--out", help="Folder for a system's figures (default figures/<name>)."),
    fields: Optional[str] = typer.Option(None, "--fields", help="Field grid for a system's field-RMS map."),
    pupil: str = typer.Option("polar:45x45", "--pupil", help="Pupil sampling for a system's figures."),
):
    """Write the figures (PNG) and an HTML page for a run directory, or a system's figures."""
    p = Path(target)
    if p.is_dir():
        from ..analysis.rundir import RunDir

        if RunDir(p).invert_yaml.is_file() and not RunDir(p).summary.is_file():
            report_invert(p)
            return
        report_run(p)
        return
    sysm = load_system(target)
    from ..analysis.rundir import safe_name

    dest = out or Path("figures") / safe_name(sysm.name or Path(target).stem)
    for title, path in system_figures(sysm, dest, fields=fields, pupil=pupil):
        typer.echo(f"{title}: {path}")

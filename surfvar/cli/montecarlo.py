"""``surfvar montecarlo RUN_DIR``: the Monte Carlo verification of a run directory.

The work is :func:`surfvar.montecarlo` (the Monte Carlo of :mod:`surfvar.analysis.montecarlo`,
then its figures); this module parses, shows progress and prints the table.
"""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import ProgressBars, ProgressLines, app, console, duration, fmt, json_text


def _interval(iv, spec: str = ".3g", pct: bool = False) -> str:
    """A confidence interval: ``[lo, hi]``, or ``lo–hi%`` for a share."""
    if not iv:
        return "-"
    if pct:
        return f"{fmt(100 * iv[0], '.1f')}–{fmt(100 * iv[1], '.1f')}%"
    return f"[{fmt(iv[0], spec)}, {fmt(iv[1], spec)}]"


def _rate_cell(k, n, iv=None) -> str:
    """A table cell for a share: "98.5 % 197/200 [96.1–99.6]" (count and Wilson 95 % interval
    always beside the rate)."""
    from ..analysis.readout import rate

    r = rate(k, n, iv)
    if r["share"] is None:
        return f"– 0/{n}"
    return f"{100 * r['share']:.1f} % {r['k']}/{r['n']} [{100 * r['interval'][0]:.1f}–{100 * r['interval'][1]:.1f}]"


def _band_table(con, bands: list, doc: dict) -> None:
    """The band sampler's table: acceptance, escape and process yield side by side, each with its
    count and Wilson interval; the PV on each band's class reference."""
    from rich.table import Table

    con.print("band sampler: errors of each band's own class; accepted = inside the envelope at every check "
              "point; escape = accepted with PV > W_exp; process yield = every drawn error with PV ≤ W_exp "
              "(without the specification); rates as % count [95 % Wilson interval]")
    rs = doc.get("ray_set")
    if rs:
        con.print(f"traced on fields {rs['fields']} × pupil {rs['pupil']} "
                  + ("(independent of the analysis's " if rs.get("independent") else "(the analysis's own: ")
                  + f"{rs['analysis_fields']} × {rs['analysis_pupil']})")
    t = Table(show_header=True, header_style="bold")
    for col in ("band", "trials", "scale", "accepted", "escape (of accepted)", "process yield", "reference",
                "PV med (λ)", "PV p95 (λ)", "PV max (λ)", "width RMS (µm)", "time (s)"):
        t.add_column(col, justify="right")
    for bd in bands:
        b = bd["band"]
        w = bd.get("worst_pv_waves") or {}
        smp = bd.get("band_sampler", {})
        if smp.get("scale") == "slope":
            scale = f"S ~ U[{smp['slope_urad'][0]:g}, {smp['slope_urad'][1]:g}] µrad"
        else:
            scale = f"RMS {fmt(smp.get('rms_um'), '.3g')} µm"
        n, n_acc = int(bd["trials"]), int(bd["accepted_trials"])
        k_esc = int(bd.get("escaped_trials", 0))
        k_all = int(round(float(bd.get("process_yield") or 0.0) * n))
        t.add_row(f"{b['lo']:g}:{b['hi']:g}" + (" (unbounded)" if bd.get("unbounded") else ""), str(n), scale,
                  _rate_cell(n_acc, n, bd.get("acceptance_rate_interval")),
                  _rate_cell(k_esc, n_acc, bd.get("escape_rate_interval")),
                  _rate_cell(k_all, n, bd.get("process_yield_interval")), str(bd.get("reference")),
                  *(fmt(v, ".4g", inf=False) for v in (w.get("median"), w.get("p95"), w.get("max"),
                                                        bd.get("variation_rms_um"))),
                  fmt(bd["trace"]["seconds"], ".1f", inf=False))
    con.print(t)
    none = [bd for bd in bands if bd["accepted_trials"] == 0]
    if none:
        con.print("[yellow]note:[/yellow] no drawn error of band(s) "
                  + ", ".join(f"{bd['band']['lo']:g}:{bd['band']['hi']:g}" for bd in none)
                  + " lies inside its envelope at every check point, so there is no escape rate to report "
                    "(the envelope is narrower than the errors of its class at some point)")
    few = [bd for bd in bands if 0 < bd["accepted_trials"] < 30]
    for bd in few:
        iv = bd.get("escape_rate_interval") or [0, 1]
        con.print(f"[yellow]note:[/yellow] band {bd['band']['lo']:g}:{bd['band']['hi']:g}: its escape rate rests on "
                  f"{bd['accepted_trials']} accepted trial(s) of {bd['trials']}; the 95 % interval reaches "
                  f"{100 * iv[1]:.0f} % (more --trials narrow it)")


def _worst_table(con, doc: dict) -> None:
    """``--sampler worst``: the analysis's stored worst errors re-traced, per band."""
    from rich.table import Table

    rs = doc.get("ray_set") or {}
    con.print(f"[bold]{doc.get('system')}[/bold] surface {doc['surface']}: the analysis's worst errors of each band "
              f"re-traced on fields {rs.get('fields')} × pupil {rs.get('pupil')} ({doc['fields']} fields × "
              f"{doc['rays_per_field']} rays"
              + (", independent of the analysis's" if rs.get("independent") else ", the analysis's own rays")
              + f"); exact best-tilt PV in every field; W {doc['threshold_waves']:g} λ; {doc['settings'].get('executor')}")
    t = Table(show_header=True, header_style="bold")
    for col in ("band", "errors", "inside envelope", "worst PV (λ)", "/ W", "worst error", "worst field",
                "> W", "> 1.01 W", "analysis worst (λ)", "time (s)"):
        t.add_column(col, justify="right")
    for bd in doc["bands"]:
        b = bd["band"]
        wf = bd.get("worst_field")
        t.add_row(f"{b['lo']:g}:{b['hi']:g}", str(bd["errors_traced"]), str(bd["inside_envelope"]),
                  fmt(bd.get("worst_pv_waves"), ".4f", inf=False), fmt(bd.get("worst_over_threshold"), ".4f", inf=False),
                  "-" if bd.get("worst_error") is None else str(bd["worst_error"]),
                  "-" if not wf else f"({wf[0]:g}, {wf[1]:g})",
                  ("[red]" if bd["above_threshold"] else "") + str(bd["above_threshold"]),
                  str(bd["above_threshold_by_more_than_1pct"]),
                  fmt(bd.get("analysis_worst_pv_waves"), ".4f", inf=False), fmt(bd["trace"]["seconds"], ".1f", inf=False))
    con.print(t)
    con.print(f"results in {doc.get('path', 'RUN_DIR/montecarlo/worst_errors.yaml')} and the per-error CSVs beside it")


@app.command("montecarlo")
def montecarlo_cmd(
    run_dir: Path = typer.Argument(..., help="Run directory written by `surfvar analyze`."),
    band: Optional[List[str]] = typer.Option(None, "--band", metavar="LO:HI", help="Band to test, repeatable (default: all)."),
    trials: int = typer.Option(2000, "--trials", metavar="N", help="Trials per band."),
    seed: int = typer.Option(0, "--seed", metavar="S", help="Base seed (each trial has its own stream)."),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", metavar="J", help="Worker processes (default: CPUs)."),
    traditional: bool = typer.Option(False, "--traditional", help="Also find the traditional σ90 (Noll Z5..Z37)."),
    traditional_trials: Optional[int] = typer.Option(None, "--traditional-trials", metavar="N", help="Trials per σ (default: min(N, 500))."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="ADDR", help="Dask: 'local' or an address (extra 'distributed')."),
    resume: bool = typer.Option(False, "--resume", help="Keep finished trials and compute the rest."),
    threshold: Optional[float] = typer.Option(None, "--threshold", metavar="W", help="W in waves (default: the analysis's)."),
    sampler: Optional[str] = typer.Option(None, "--sampler", metavar="KIND", help="band (guaranteed runs) | stress (paper runs) | worst (the analysis's worst errors re-traced)."),
    walk_steps: int = typer.Option(4, "--walk-steps", metavar="N", help="Hit-and-run moves per trial (stress)."),
    fields: Optional[str] = typer.Option(None, "--fields", metavar="SPEC", help="Field grid of the trials (default: README)."),
    pupil: Optional[str] = typer.Option(None, "--pupil", metavar="SPEC", help="Pupil grid of the trials (default: README)."),
    reference: str = typer.Option("fixed", "--reference", metavar="REF", help="fixed | centroid | chief (stress sampler)."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Skip the PV histograms and report.html."),
    as_json: bool = typer.Option(False, "--json", help="Print montecarlo.yaml as JSON."),
):
    """Monte Carlo verification of each band's envelope (README, "surfvar montecarlo")."""
    from .. import montecarlo
    from ..analysis.montecarlo import REFERENCES, MonteCarloInterrupted

    if not run_dir.is_dir():
        from ..errors import InputError

        raise InputError(f"{run_dir}: no such run directory")
    import time

    bars = ProgressBars(not as_json, columns=("done/total", "trials", "elapsed", "remaining"))
    lines = ProgressLines(True)           # off a terminal: one line per finished band / σ evaluation
    started: dict = {}
    reported: set = set()

    def on_trials(label: str, done: int, total: int) -> None:
        bars.update(label, completed=done, total=total)
        now = time.perf_counter()
        if label.startswith("traditional") and done == 0:
            bars.restart(label, total)     # one bar, restarted for every σ evaluated
            started[label] = now
            return
        t0 = started.setdefault(label, now)
        if done >= total and (label, t0) not in reported:
            reported.add((label, t0))
            if label.startswith("traditional"):
                lines(f"{label}: σ evaluation {sum(1 for r in reported if r[0] == label)} done, {total} trials in "
                      f"{duration(now - t0)}")
            else:
                lines(f"{label}: {total} trials done in {duration(now - t0)}")

    try:
        with bars:
            res = montecarlo(run_dir, bands=band or None, trials=trials, seed=seed, jobs=jobs, scheduler=scheduler,
                             traditional=traditional, traditional_trials=traditional_trials, threshold=threshold,
                             resume=resume, walk_steps=walk_steps, reference=reference, sampler=sampler, fields=fields, pupil=pupil, figures=not no_figures,
                             progress=on_trials if (bars.active or lines.active) else None)
    except MonteCarloInterrupted as exc:
        from rich.markup import escape

        console(stderr=True, min_width=80).print(f"[yellow]interrupted:[/yellow] {escape(str(exc))}")
        raise typer.Exit(130) from None
    doc = res.summary
    if doc.get("kind") == "worst-errors":
        if as_json:
            typer.echo(json_text(doc))
        else:
            _worst_table(console(min_width=150), dict(doc, path=f"{run_dir}/montecarlo/worst_errors.yaml"))
        return
    if not no_figures:
        # report.html shows the Monte Carlo beside each band's numbers: rewrite it
        from .report import report_run

        report_run(run_dir, quiet=True)
    if as_json:
        typer.echo(json_text(doc))
        return
    from rich.table import Table

    con = console(min_width=190)
    st = doc["settings"]
    ref = doc.get("reference", REFERENCES[0])
    nf = doc["fields"]
    con.print(f"[bold]{doc.get('system')}[/bold] surface {doc['surface']}: W_exp {doc['threshold_waves']:g} λ PV, "
              f"{nf} field{'s' if nf != 1 else ''} × {doc['rays_per_field']} rays, {st['trials']} trials per band, "
              f"seed {st['seed']}, {st.get('executor')}; nominal max PV {doc['nominal_pv_waves']['max']:.4f} λ on the "
              f"{ref} reference")
    others = [r for r in REFERENCES if r != ref]
    short = {"fixed": "the nominal reference spheres, held fixed as in the analysis",
             "centroid": "each trial's chief-ray sphere less piston and tilt",
             "chief": "a sphere centred on each trial's chief-ray image point"}
    if any(not bd.get("earlier") and bd.get("sampler") != "band" for bd in doc["bands"]):
        con.print(f"pass/fail on the PV to the [bold]{ref}[/bold] reference ({short.get(ref, ref)}); "
                  f"yields to the {' and '.join(others)} references alongside (--reference)")
    band_rows = [bd for bd in doc["bands"] if not bd.get("earlier") and bd.get("sampler") == "band"]
    if band_rows:
        _band_table(con, band_rows, doc)
    t = Table(show_header=True, header_style="bold")
    if ref not in REFERENCES:
        ref = st.get("reference_listed") or REFERENCES[0]
        others = [r for r in REFERENCES if r != ref]
    for col in ("band", "trials", f"yield ({ref})", "pair yield", *[f"yield ({r})" for r in others],
                "PV med (λ)", "PV p95 (λ)", "PV max (λ)", "width RMS (µm)", "σ90 trad (µm)", "ratio", "exact", "time (s)"):
        t.add_column(col, justify="right")
    trad = doc.get("traditional")
    earlier = [bd for bd in doc["bands"] if bd.get("earlier")]
    for bd in doc["bands"]:
        if bd.get("earlier") or bd.get("sampler") == "band":
            continue
        b = bd["band"]
        w = bd["worst_pv_waves"]
        byr = bd.get("by_reference", {})
        n = int(bd["trials"])
        t.add_row(f"{b['lo']:g}:{b['hi']:g}", str(n),
                  _rate_cell(bd.get("passing_trials", round(bd["yield_trials"] * n)), n, bd["yield_trials_interval"]),
                  _rate_cell(bd.get("passing_pairs", round(bd["yield_pairs"] * bd.get("pairs", n))), bd.get("pairs", n),
                             bd.get("yield_pairs_interval")),
                  *[_rate_cell(round(byr.get(r, {}).get("yield_trials", 0.0) * n), n,
                               byr.get(r, {}).get("yield_trials_interval")) if r in byr else "-" for r in others],
                  *(fmt(v, ".4g", inf=False) for v in (w.get("median"), w.get("p95"), w.get("max"),
                                                        bd["variation_rms_um"], bd.get("traditional_sigma_90_um"))),
                  fmt(bd.get("variation_rms_over_sigma_90"), ".3g", inf=False),
                  str(bd["trace"]["exact_retraces"]), fmt(bd["trace"]["seconds"], ".1f", inf=False))
    if t.row_count:
        con.print(t)
    if earlier:
        con.print("montecarlo.yaml also keeps earlier results for band(s) "
                  + ", ".join(f"{bd['band']['lo']:g}:{bd['band']['hi']:g}" for bd in earlier))
    strict = [bd for bd in band_rows if doc["threshold_waves"] != doc.get("analysis_threshold_waves",
                                                                       doc["threshold_waves"])]
    if strict:
        con.print(f"note: --threshold {doc['threshold_waves']:g} λ differs from the analysis's W "
                  f"{doc['analysis_threshold_waves']:g} λ: the guaranteed envelopes keep every accepted error within "
                  f"{doc['analysis_threshold_waves']:g} λ; escapes here count accepted errors above "
                  f"{doc['threshold_waves']:g} λ (a different W than the envelope was made for)")
    loose = [bd for bd in doc["bands"] if not bd.get("earlier") and bd.get("sampler") != "band"
             and bd.get("envelope_worst_pv_waves") is not None
             and bd["envelope_worst_pv_waves"] > doc["threshold_waves"]]
    if loose:
        con.print("note: a surface inside the envelope can reach PV "
                  + ", ".join(f"{bd['envelope_worst_pv_waves']:.3g} λ (band {bd['band']['lo']:g}:{bd['band']['hi']:g})"
                              for bd in loose)
                  + f" > W_exp {doc['threshold_waves']:g} λ (first order, fixed spheres): the least-squares envelope is "
                    "not a guarantee, and these yields depend on the trial distribution (--walk-steps) and the fields "
                    "tested")
    for bd in doc["bands"]:
        if not bd.get("earlier") and bd.get("distinct_trials", 3) <= 2 < bd["trials"]:
            b = bd["band"]
            con.print(f"[yellow]note:[/yellow] band {b['lo']:g}:{b['hi']:g}: every trial coincides with the band's "
                      "upper or lower surface (inside the envelope at every footprint point the slope band admits "
                      "nothing else); its yield is the forward check of those two surfaces")
    if trad:
        con.print(("earlier " if trad.get("earlier") else "")
                  + f"traditional tolerance ({trad['terms']}, {trad['trials']} trials per σ): σ_90 = "
                  f"{trad['sigma_90_um']:.4g} µm RMS, 95% interval {_interval(trad['sigma_90_interval_um'], spec='.4g')} µm; "
                  f"pass share there {_rate_cell(round(trad['pass_share_at_sigma_90'] * trad['trials']), trad['trials'], trad['pass_share_interval'])} "
                  f"(PV to the "
                  f"{trad.get('reference', 'chief')} reference"
                  + "".join(f", {r} {_rate_cell(round(v['yield_trials'] * trad['trials']), trad['trials'], v.get('yield_trials_interval'))}"
                            for r, v in trad.get("by_reference_at_sigma_90", {}).items() if r != trad.get("reference"))
                  + f"), {len(trad['evaluations'])} σ evaluated in {trad['seconds']:.1f} s")
    con.print(f"results in {run_dir}/montecarlo.yaml and {run_dir}/montecarlo/"
              + (" (figures in figures/, report.html updated)" if doc.get("figures") else ""))

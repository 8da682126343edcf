"""``surfvar analyze SYSTEM``: the tolerance bands of one surface, and the table of their results.

Exit status: 0 when every band keeps its own bounds, 3 (:data:`EXIT_UNTRUSTED`) when all results
were written but some band did not (its SlopeRMS ended outside the band, a band surface's forward
PV is above W, a paper envelope can reach a PV above W, or no envelope exists: the table,
summary.yaml ``stats.trusted`` / ``warnings`` say which), 130 on Ctrl-C (the finished bands are
kept and a re-run resumes them), 1 or 2 for errors.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional

import typer

from ..errors import InputError
from .common import (GLASS_FALLBACK_HELP, GLASS_SUBSTITUTE_HELP, ProgressBars, ProgressLines, app, console, duration, ensure_run_dir, fmt,
                     json_text, load_system)

EXIT_UNTRUSTED = 3

ENVELOPE_HELP = "guaranteed (default): every band error between the maps passes; paper: Eqs. 3–5, no guarantee."
ALIGNMENT_HELP = "piston-tilt (default) | piston | none: what the assembly sets (guaranteed envelope only)."
CLASS_HELP = "slope-rms (default, µrad) | slope-max (µrad) | height-rms (nm) | a plugin's: what a band reads in."
FORMULATION_HELP = "gauss-newton (fast, default) | fermat (the paper's inner problem; slow, hours for a sweep)."


def sweep_bands(spec: str) -> list[str]:
    """``"0:8:0.5"`` → ``["0:0.5", "0.5:1", ..., "7.5:8"]``."""
    parts = spec.split(":")
    try:
        lo, hi, step = (float(v) for v in parts)
    except ValueError:
        raise InputError(f"--sweep {spec!r}: expected LO:HI:STEP, e.g. 0:8:0.5") from None
    if not (step > 0) or not (hi > lo >= 0) or (hi - lo) / step > 1000:
        raise InputError(f"--sweep {spec!r}: need 0 <= LO < HI and 0 < STEP with at most 1000 bands")
    n = int(math.ceil((hi - lo) / step - 1e-9))
    edges = [lo + i * step for i in range(n)] + [hi]
    return [f"{a:.10g}:{b:.10g}" for a, b in zip(edges[:-1], edges[1:])]


def one_surface(surfaces: List[str]) -> str:
    """The one ``--surface`` of a run. Joint analysis of several surfaces (their errors adding in
    the wavefront, W shared) is not implemented yet, so a second ``--surface`` is refused here —
    the one place to change when it lands — rather than silently dropped."""
    if len(surfaces) > 1:
        raise InputError(f"--surface given {len(surfaces)} times ({', '.join(surfaces)}): surfvar analyzes one surface "
                         "per run (joint analysis of several surfaces is not implemented yet); run `surfvar analyze` "
                         "once per surface, each with its own -o RUN_DIR")
    return surfaces[0]


def plural(n: int, word: str, many: str | None = None) -> str:
    """``"1 field"``, ``"35 fields"``."""
    return f"{n} {word if n == 1 else (many or word + 's')}"


class _Progress:
    """What `surfvar analyze` shows while it works: bars on a terminal; off a terminal one line
    per band (and per outer iteration of the slow fermat formulation) with an estimate of the
    time left; and the bands finished so far (what Ctrl-C keeps)."""

    def __init__(self, bars: ProgressBars, lines: ProgressLines, n_bands: int, slow: bool, max_outer: int):
        self.bars, self.lines = bars, lines
        self.n_bands, self.slow, self.max_outer = n_bands, slow, max_outer
        self.kept: list[str] = []          # labels of bands finished and saved, or resumed
        self.resumed: list[str] = []
        self.side_start: dict = {}
        self.side_iters: list[int] = []    # iterations of finished sides (for the estimate)
        self.sides_done = 0
        self._last = None

    @property
    def wanted(self) -> bool:
        return self.bars.active or self.lines.active

    def _time_left(self, label: str, it: int, now: float) -> str:
        per = (now - self.side_start.get(label, now)) / max(it, 1)
        this_side = (self.max_outer - it) * per
        typical = (sum(self.side_iters) / len(self.side_iters)) if self.side_iters else self.max_outer
        left = 2 * (self.n_bands - len(self.kept)) - self.sides_done - 1
        rest = max(left, 0) * typical * per
        return (f"{duration(per)} per iteration; this side at most {duration(this_side)} more "
                f"(cap {self.max_outer}), {max(left, 0)} side(s) after it ≈ {duration(rest)}")

    def iteration(self, label: str, it: int, f1: float) -> None:
        import time

        now = time.perf_counter()
        if it < 0:
            self.bars.update(label, f1="resumed")
            return
        if it == 0:
            if self._last is not None:
                self.side_iters.append(self._last)
                self.sides_done += 1
            self.side_start[label] = now
            self._last = 0
            self.bars.update(label, completed=0, f1="-", eta="")
            return
        self._last = it
        eta = self._time_left(label, it, now) if self.slow else ""
        self.bars.update(label, completed=it, f1=(f"{f1:.4g} λ" if math.isfinite(f1) else "not certified"), eta=eta)
        if self.slow:
            self.lines(f"band {label}: outer iteration {it}, f1 {f1:.4g} λ; {eta}")

    def band(self, bd: dict, resumed: bool) -> None:
        b = bd["band"]
        lab = f"{b['lo']:g}:{b['hi']:g}"
        self.kept.append(lab)
        if self._last is not None and not resumed:
            self.side_iters.append(self._last)
            self.sides_done = 0
            self._last = None
        if resumed:
            self.resumed.append(lab)
            self.lines(f"band {lab}: resumed (finished by an earlier run with the same inputs)")
            return
        st = bd["stats"]
        sd = bd["sides"]
        if st.get("envelope") == "guaranteed":
            text = (f"band {lab} done in {bd['seconds']:.1f} s ({len(self.kept)}/{self.n_bands}): "
                    + ("unbounded (any error of the band passes)" if st.get("unbounded") else
                       f"no envelope exists (the nominal PV {fmt(st.get('smallest_threshold_waves'), '.4f')} λ is "
                       "above W)" if st.get("envelope_exists") is False else
                       f"guaranteed, mean width {fmt(st.get('width_mean_um', st.get('variation_mean_um')), '.4g')} µm")
                    + f", worst PV {fmt(st.get('worst_pv_waves'), '.4f')} λ (real rays, {st.get('reference')} reference)")
            if bd.get("warnings"):
                text += " — NOT TRUSTED: " + "; ".join(bd["warnings"])
            self.lines(text)
            self.bars.print(text)
            return
        text = (f"band {lab} done in {bd['seconds']:.1f} s ({len(self.kept)}/{self.n_bands}): mean width "
                f"{fmt(st.get('width_mean_um', st.get('variation_mean_um')), '.4g')} µm, SlopeRMS {fmt(sd['upper']['slope_rms_eq8_urad'], '.4g')}"
                f" / {fmt(sd['lower']['slope_rms_eq8_urad'], '.4g')} µrad, fwd max PV "
                f"{fmt(sd['upper'].get('forward_max_pv_waves'), '.4f')} / {fmt(sd['lower'].get('forward_max_pv_waves'), '.4f')} λ")
        if bd.get("warnings"):
            text += " — NOT TRUSTED: " + "; ".join(bd["warnings"])
        self.lines(text)
        self.bars.print(text)


@app.command("analyze", epilog="Exit status: 0 every band holds; 3 results written but some band is not to be "
                               "trusted (see its warning); 130 interrupted (a re-run resumes); 1 or 2 errors.")
def analyze_cmd(
    system: str = typer.Argument(..., help="Prescription file or bundled sample name."),
    surface: List[str] = typer.Option(..., "--surface", metavar="K", help="Surface: index or label (one per run)."),
    threshold: float = typer.Option(..., "--threshold", metavar="W", help="Wavefront PV limit (waves)."),
    band: List[str] = typer.Option([], "--band", metavar="LO:HI", help="Band, repeatable (µrad, or cycles/D)."),
    sweep: Optional[str] = typer.Option(None, "--sweep", metavar="LO:HI:STEP", help="Consecutive bands (Fig. 14)."),
    band_kind: str = typer.Option("slope", "--band-kind", metavar="KIND", help="slope (µrad, Eq. 8) | frequency (cycles/D)."),
    basis: str = typer.Option("zernike", "--basis", metavar="NAME", help="Error basis plugin."),
    terms: int = typer.Option(70, "--terms", metavar="N", help="Basis terms (≤ fields × rays per field)."),
    solver: Optional[str] = typer.Option(None, "--solver", metavar="NAME", help="Inner solver plugin."),
    formulation: str = typer.Option("gauss-newton", "--formulation", metavar="NAME", help=FORMULATION_HELP),
    method: str = typer.Option("real-ray", "--method", metavar="NAME", help="real-ray | normal-projection (one-step baseline)."),
    fields: str = typer.Option("grid:5x7", "--fields", metavar="SPEC", help="Field grid (README, Command line)."),
    pupil: str = typer.Option("polar:45x45", "--pupil", metavar="SPEC", help="Pupil grid (README, Command line)."),
    out: Optional[Path] = typer.Option(None, "-o", "--out", metavar="RUN_DIR", help="Default runs/<system>-s<K>."),
    no_resume: bool = typer.Option(False, "--no-resume", help="Recompute finished bands."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Skip the figures and report.html."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON only."),
    glass_fallback: str = typer.Option("none", "--glass-fallback", metavar="HOW", help=GLASS_FALLBACK_HELP),
    glass_substitute: str = typer.Option("none", "--glass-substitute", metavar="HOW", help=GLASS_SUBSTITUTE_HELP),
    envelope: str = typer.Option("guaranteed", "--envelope", metavar="KIND", help=ENVELOPE_HELP),
    alignment: Optional[str] = typer.Option(None, "--alignment", metavar="KIND", help=ALIGNMENT_HELP),
    error_class: str = typer.Option("slope-rms", "--class", metavar="NAME", help=CLASS_HELP),
    sampling_length: float = typer.Option(0.0, "--sampling-length", metavar="MM",
                                          help="slope-max: slope over this length (0: the gradient)."),
    frequency: Optional[str] = typer.Option(None, "--frequency", metavar="LO:HI",
                                            help="height-rms: frequency band (cycles/D; default all terms)."),
    envelope_terms: Optional[int] = typer.Option(None, "--envelope-terms", metavar="N",
                                                 help="Basis columns of the guaranteed maps (default 45)."),
    coverage: str = typer.Option("dense", "--coverage", metavar="SET",
                                 help="dense (default: pupil ×2 and mid fields) | analysis (its own rays only)."),
):
    """Upper and lower permissible surface maps per band (README, "surfvar analyze")."""
    import inspect

    from ..analysis.tolerance import analyze

    surface = one_surface(surface)
    bands = list(band) + (sweep_bands(sweep) if sweep else [])
    if not bands:
        raise InputError("give at least one --band LO:HI or a --sweep LO:HI:STEP")
    if out is not None:
        ensure_run_dir(out)
    sysm = load_system(system, glass_fallback=glass_fallback, glass_substitute=glass_substitute)
    k = sysm.resolve_surface(surface)
    from ..analysis.rundir import default_run_dir

    run = out or default_run_dir(sysm, system, k)
    if out is None:
        ensure_run_dir(run)
    slow = formulation == "fermat" and method != "normal-projection"
    if envelope == "paper":
        cols = ["iter {task.completed:.0f}", "f1 {task.fields[f1]}", "elapsed"] + (["{task.fields[eta]}"] if slow else [])
    else:
        cols = ["threshold {task.completed:.0f}", "worst {task.fields[f1]}", "elapsed"]
    bars = ProgressBars(not as_json, columns=tuple(cols), fields={"f1": "-", "eta": ""})
    prog = _Progress(bars, ProgressLines(True), len(bands), slow,
                     inspect.signature(analyze).parameters["max_outer"].default)
    try:
        with bars:
            res = analyze(sysm, k, threshold, bands, band_kind=band_kind, basis=basis, terms=terms, solver=solver,
                          formulation=formulation, method=method, fields=fields, pupil=pupil, run_dir=run,
                          resume=not no_resume, source=system, progress=prog.iteration if prog.wanted else None,
                          on_band=prog.band, envelope=envelope, alignment=alignment, error_class=error_class,
                          class_options=_class_options(error_class, sampling_length, frequency),
                          envelope_terms=envelope_terms, coverage=coverage)
    except KeyboardInterrupt:
        from rich.markup import escape

        err = console(stderr=True, soft_wrap=True)
        if prog.kept:
            err.print(f"[yellow]interrupted:[/yellow] {len(prog.kept)} of {len(bands)} band(s) finished and kept in "
                      f"{escape(str(run))}/bands/ ({', '.join(prog.kept)}); summary.yaml, maps and figures are "
                      "written when every band is done — run the same command again to resume")
        else:
            err.print(f"[yellow]interrupted:[/yellow] no band had finished; nothing kept in {escape(str(run))}")
        raise typer.Exit(130) from None
    if res.removed:
        kinds = sorted({p.parent.name if p.parent != Path(run) else p.name for p in res.removed})
        console(stderr=True, soft_wrap=True).print(
            f"{run} held another run: removed {plural(len(res.removed), 'file')} of it ({', '.join(kinds)}); the folder "
            "now holds this run only")
    if prog.resumed:
        console(stderr=True, soft_wrap=True).print(
            f"resumed {len(prog.resumed)} band(s) from {run}/bands/ ({', '.join(prog.resumed)}); computed "
            f"{len(bands) - len(prog.resumed)} (--no-resume recomputes all)")
    if not no_figures:
        from .report import report_run

        report_run(run, quiet=True)
    untrusted = [bd for bd in res.bands if bd.get("warnings")]
    if as_json:
        typer.echo(json_text(res.summary))
        if untrusted:
            raise typer.Exit(EXIT_UNTRUSTED)
        return
    from rich.table import Table

    con = console()
    inp = res.summary["inputs"]
    if inp.get("envelope") == "guaranteed":
        _guaranteed_table(con, res, sysm.name or system, k, threshold, basis, terms, sysm.field_type)
        _closing(con, res, run, untrusted)
        return
    con.print(f"[bold]{sysm.name or system}[/bold] surface {k} {inp['surface_label']}: W_exp {threshold:g} λ PV, "
              f"{plural(inp['n_fields'], 'field')} × {inp['rays_per_field']} rays, basis {basis} ({terms}), "
              f"{inp['formulation']} / {inp['solver']}; {nominal_line(res.summary, 'fixed')}")
    t = Table(show_header=True, header_style="bold")
    for col in ("band", "side", "f1 (λ)", "Slope Eq8 (µrad)", "Slope Eq6 (µrad)", "iters", "conv",
                "fwd max PV (λ, chief)", "mean width (µm)", "loosest (µm)", "tightest (µm)", "env. worst PV (λ, fixed)",
                "trusted", "time (s)"):
        t.add_column(col, justify="right")
    for bd in res.bands:
        b = bd["band"]
        lab = f"{b['lo']:g}:{b['hi']:g}"
        st = bd["stats"]
        for side in ("upper", "lower"):
            d = bd["sides"][side]
            up = side == "upper"
            pv = d.get("forward_max_pv_waves")
            pv_txt = fmt(pv, ".4f")
            if pv is not None and pv > threshold:
                pv_txt = f"[red]{pv_txt}[/red]"
            trusted = st.get("trusted", True)
            env = st.get("envelope_worst_pv_waves")
            env_txt = fmt(env, ".3f")
            if env is not None and env > threshold:
                env_txt = f"[red]{env_txt}[/red]"
            t.add_row(lab if up else "", side, fmt(d["f1_waves"], ".3g"),
                      fmt(d["slope_rms_eq8_urad"], ".4g"), fmt(d["slope_rms_eq6_urad"], ".4g"),
                      str(d["iterations"]), "yes" if d["converged"] else "[red]no[/red]", pv_txt,
                      fmt(st.get("width_mean_um", st.get("variation_mean_um")), ".4g") if up else "",
                      fmt(st["loosest_um"], ".4g") if up else "",
                      fmt(st["tightest_um"], ".4g") if up else "",
                      env_txt if up else "",
                      ("yes" if trusted else "[red]NO[/red]") if up else "",
                      fmt(bd["seconds"], ".2f") if up else "")
    con.print(t)
    if any(bd["sides"][side].get("forward_max_pv_waves") is not None for bd in res.bands for side in ("upper", "lower")):
        con.print("fwd max PV: each band surface on the analyzed surface, traced the normal way (its own exit pupil, PV to "
                  "each field's chief ray); f1 is the residual to the fixed nominal reference spheres")
    con.print("mean width, loosest, tightest: the envelope's width upper − lower over the footprint (its mean, largest "
              "and smallest value: the room a surface has, not a surface-error RMS). env. worst PV: the most a surface "
              "lying between upper and lower at every footprint point can reach (first order, fixed reference spheres); "
              "above W_exp the envelope is a least-squares band, not a guarantee — `surfvar montecarlo RUN_DIR` "
              "measures how often random surfaces inside it pass")
    _readout_lines(con, res.summary)
    _closing(con, res, run, untrusted)


def nominal_line(summary: dict, *refs: str) -> str:
    """"nominal max PV 0.5055 λ on the fixed reference (to chief), 0.412 λ best-tilt (the bands'
    reference)": the nominal PV stated on every reference the run's bands use."""
    by = summary.get("nominal_pv_by_reference") or {}
    fixed = (by.get("fixed") or summary.get("nominal_pv_waves") or {}).get("max")
    parts = [f"nominal max PV {fmt(fixed, '.4f')} λ on the fixed reference (to chief)"]
    for r in refs:
        if r != "fixed" and r in by:
            parts.append(f"{fmt(by[r]['max'], '.4f')} λ on the {r} reference (the bands' reference)")
    return ", ".join(parts)


def _readout_lines(con, summary: dict) -> None:
    """Under the table: bands that share one map, and what + and − mean as material."""
    from ..analysis.readout import map_group_sentences, sense_sentence

    for line in map_group_sentences(summary.get("bands", [])):
        con.print(line)
    sense = summary.get("surface_sense")
    if sense and any(bd.get("error_surface", {}).get("upper") for bd in summary.get("bands", [])):
        con.print(f"maps: {sense_sentence(sense)}; the upper map is {sense['upper']}, the lower map "
                  f"{sense['lower']}")


def _closing(con, res, run, untrusted) -> None:
    for bd in untrusted:
        b = bd["band"]
        con.print(f"[red]warning:[/red] band {b['lo']:g}:{b['hi']:g} is not to be trusted: " + "; ".join(bd["warnings"]))
    con.print(f"results in {run}/ (summary.yaml, maps/, forward/, sweep.csv, figures/, report.html)")
    if untrusted:
        con.print(f"exit status {EXIT_UNTRUSTED}: {len(untrusted)} of {len(res.bands)} band(s) not to be trusted (the "
                  "warnings above say why)")
        raise typer.Exit(EXIT_UNTRUSTED)


def _class_options(name: str, sampling_length: float, frequency) -> dict:
    """The options of the class ``name`` from the command line (each refused for another class)."""
    opts: dict = {}
    if sampling_length:
        if name != "slope-max":
            raise InputError(f"--sampling-length applies to --class slope-max, not {name}")
        opts["sampling_length_mm"] = float(sampling_length)
    if frequency is not None:
        if name != "height-rms":
            raise InputError(f"--frequency applies to --class height-rms, not {name}")
        parts = str(frequency).split(":")
        try:
            lo, hi = (float(v) for v in parts)
        except ValueError:
            raise InputError(f"--frequency {frequency!r}: expected LO:HI in cycles per footprint diameter") from None
        if not 0 <= lo <= hi:
            raise InputError(f"--frequency {frequency!r}: need 0 <= LO <= HI")
        opts["frequency"] = [lo, hi]
    return opts


def _guaranteed_table(con, res, name, k, threshold, basis, terms, kind: str = "angle") -> None:
    """The table of a guaranteed run: per band the envelope's width, its real-ray worst case (on
    the band's reference, with the field where it occurs), and what it is compared with (the class
    alone, the constant tolerance t0)."""
    from rich.table import Table

    from ..analysis.readout import field_text

    inp = res.summary["inputs"]
    refs = sorted({str(bd["stats"].get("reference")) for bd in res.bands if bd["stats"].get("reference")})
    con.print(f"[bold]{name}[/bold] surface {k} {inp['surface_label']}: W_exp {threshold:g} λ PV, guaranteed "
              f"envelope, alignment {inp['alignment']}, {plural(inp['n_fields'], 'field')} × {inp['rays_per_field']} rays, "
              f"basis {basis} ({terms}); {nominal_line(res.summary, *refs)}")
    t = Table(show_header=True, header_style="bold")
    for col in ("band", "mean width (µm)", "loosest (µm)", "tightest (µm)", "worst PV (λ)", "worst field",
                "certified (λ)", "class alone (λ)", "σ", "t0 (µm)", "trusted", "time (s)"):
        t.add_column(col, justify="right")
    for bd in res.bands:
        b = bd["band"]
        st = bd["stats"]
        unb = st.get("unbounded")
        pv = st.get("worst_pv_waves")
        pv_txt = fmt(pv, ".4f")
        if pv is not None and pv > threshold * 1.01:
            pv_txt = f"[red]{pv_txt}[/red]"
        none = st.get("envelope_exists") is False
        t.add_row(f"{b['lo']:g}:{b['hi']:g}",
                  "[green]unbounded[/green]" if unb else "[red]no envelope[/red]" if none
                  else fmt(st.get("width_mean_um", st.get("variation_mean_um")), ".4g"),
                  "—" if unb else fmt(st["loosest_um"], ".4g"),
                  "—" if unb else fmt(st["tightest_um"], ".4g"), pv_txt,
                  field_text(st.get("worst_pv_field"), kind),
                  fmt(st.get("worst_pv_certified_waves"), ".4f"), fmt(st.get("class_worst_pv_waves"), ".3f"),
                  fmt(st.get("scale_sigma"), ".4g"),
                  "—" if none else fmt(st.get("constant_tolerance_t0_um"), ".4g"),
                  "yes" if st.get("trusted", True) else "[red]NO[/red]", fmt(bd["seconds"], ".1f"))
    con.print(t)
    if inp.get("band_kind") == "frequency" and basis == "zernike":
        for bd in res.bands:
            b = bd["band"]
            ns = list(range(math.ceil(2 * b["lo"] - 1e-9), math.floor(2 * b["hi"] + 1e-9) + 1))
            if ns:
                con.print(f"band {b['lo']:g}:{b['hi']:g} cycles per diameter: Zernike radial orders n = {ns[0]}…{ns[-1]} "
                          f"(n/2 = {ns[0] / 2:g}…{ns[-1] / 2:g}; the Fourier peak of order n lies near 0.34·n + 0.53 = "
                          f"{0.34 * ns[0] + 0.53:.3g}…{0.34 * ns[-1] + 0.53:.3g})")
    con.print("mean width, loosest, tightest: the envelope's width upper − lower over the footprint (its mean, largest and "
              "smallest value: the room a surface has; unbounded: any error of the band passes, no map needed). worst "
              "PV: the worst error of the band inside the envelope (or of the band alone when any error passes), traced "
              "with real rays by the analysis's adversarial search, on the " + ("best-tilt" if inp["alignment"] == "piston-tilt"
                                                                     else "fixed nominal")
              + " reference, and the field where it occurs. certified: the bound the certificate proves (first order "
              "plus the margins for the class's steepest local slope, over every check ray and field; for an unbounded "
              "band the class alone's). class alone: the band's own worst case without an envelope. σ: the envelope's "
              "scale against the pointwise one. t0: the zero-centred constant tolerance every envelope beats.")
    _readout_lines(con, res.summary)

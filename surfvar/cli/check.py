"""``surfvar check RUN_DIR MEASURED``: does a measured surface pass? Exit 0 pass, 4 fail, 2 for a map
that cannot be read or does not fit the surface (docs/checking.md)."""
from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Optional

import typer

from ..errors import InputError
from .common import app, console, fmt, json_text


def _centre(text: Optional[str]):
    if text is None:
        return None
    parts = [t for t in re.split(r"[,\s]+", text.strip()) if t]
    try:
        x, y = (float(t) for t in parts)
    except ValueError:
        raise InputError(f"--centre {text!r}: expected X,Y in mm (e.g. 0,35.5)") from None
    return (x, y)


@app.command("check")
def check_cmd(
    run: Path = typer.Argument(..., help="Run directory written by `surfvar analyze`."),
    measured: Path = typer.Argument(..., help="Measured map: Zygo MetroPro .dat, Zygo .datx, Zemax Grid Sag .DAT, "
                                              "CODE V .INT, or CSV (docs/checking.md)."),
    band: Optional[str] = typer.Option(None, "--band", help="Band LO:HI of the run (needed when it has several)."),
    surface: Optional[str] = typer.Option(None, "--surface", help="The analysed surface (index or label; a check "
                                                                  "that the map is meant for it)."),
    units: Optional[str] = typer.Option(None, "--units", help="Height unit of a CSV map: um, nm, mm or waves "
                                                              "(of surface height at --wavelength)."),
    wavelength: Optional[float] = typer.Option(None, "--wavelength", help="Test wavelength (µm) for --units waves."),
    pixel: Optional[float] = typer.Option(None, "--pixel", help="Grid step of the map (mm), for files that do not "
                                                                "state it (or to override)."),
    centre: Optional[str] = typer.Option(None, "--centre", help="X,Y (mm, local frame) of the map's centre; default "
                                                                "the file's, else the footprint's centre."),
    rotate: float = typer.Option(0.0, "--rotate", help="Turn the map counter-clockwise about local +z (degrees)."),
    flip_x: bool = typer.Option(False, "--flip-x", help="Mirror the map in x (before --rotate)."),
    negate: bool = typer.Option(False, "--negate", help="The map's heights are along local -z."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    figure: bool = typer.Option(True, "--figure/--no-figure", help="Draw RUN_DIR/check/<map>_<band>.png."),
):
    """Check a measured surface against a run: inside the envelope? real-ray PV per field against W? class?"""
    from ..shop.check import EXIT_FAIL, check
    from ..shop.measured import Placement

    if not run.is_dir():
        raise InputError(f"{run}: not a run directory")
    pl = Placement(_centre(centre), float(rotate), bool(flip_x), bool(negate))
    res = check(run, measured, band=band, surface=surface, units=units, placement=pl, pixel_mm=pixel,
                wavelength_um=wavelength)
    doc = res.to_dict()
    if figure:
        from .. import plots
        from ..analysis.bands import Band
        from ..analysis.rundir import RunDir, safe_name

        b = doc["band"]
        key = Band(float(b["lo"]), float(b["hi"]), b["kind"]).key
        out = RunDir(run).check_figure(f"{safe_name(Path(measured).stem, 'map')}_{key}")
        doc["figure"] = str(plots.check_residual(res, out))
    if as_json:
        typer.echo(json_text(doc))
    else:
        _print(doc)
    if not doc["pass"]:
        sys.exit(EXIT_FAIL)


def _print(doc: dict) -> None:
    from rich.table import Table

    con = console()
    W = doc["threshold_waves"]
    b = doc["band"]
    con.print(f"{doc['measured']} on surface {doc['surface']} {doc['surface_label']}, band {b['lo']:g}–{b['hi']:g} "
              f"({b['kind']}), W {W:g} λ PV, {doc['alignment']} alignment, {doc['reference']} reference", markup=False)
    mp = doc["map"]
    con.print(f"map: {fmt(mp['pv_um'], '.4g')} µm PV, {fmt(mp['rms_um'], '.4g')} µm RMS after alignment "
              f"(piston {fmt(mp['piston_um'], '.4g')} µm, tilt {fmt(mp['tilt_x_urad'], '.4g')}, "
              f"{fmt(mp['tilt_y_urad'], '.4g')} µrad removed); covers {mp['coverage']:.1%} of the footprint; "
              f"{mp['placement']}", markup=False)
    env = "inside" if doc["inside_envelope"] else f"OUTSIDE by up to {fmt(doc['max_excess_um'], '.4g')} µm " \
                                                  f"({doc['excursion_points']} of {doc['grid_points']} grid points)"
    con.print(f"1. envelope: {env}", markup=False)
    t = Table("field", "PV (λ)", "nominal PV (λ)", "≤ W", title=None)
    for f in doc["fields"]:
        t.add_row(f"{f['field_x']:g}, {f['field_y']:g}", fmt(f["pv_waves"], ".4f"), fmt(f["nominal_pv_waves"], ".4f"),
                  "yes" if f["pass"] else "NO")
    con.print(f"2. real rays: worst PV {fmt(doc['worst_pv_waves'], '.4f')} λ against W {W:g} λ", markup=False)
    con.print(t)
    cv = doc["class_value"]
    mem = {True: "in the class", False: "NOT in the class", None: "no scalar cap"}[cv.get("member")]
    con.print(f"3. class: {cv['statement']}: SlopeRMS {fmt(cv['slope_rms_urad'], '.4g')} µrad, max slope "
              f"{fmt(cv['max_slope_urad'], '.4g')} µrad, RMS {fmt(cv['rms_um'], '.4g')} µm ({mem})", markup=False)
    for n in doc.get("notes", []):
        con.print(f"note: {n}", markup=False)
    if doc.get("figure"):
        con.print(f"figure: {doc['figure']}", markup=False)
    con.print("PASS" if doc["pass"] else "FAIL", style="bold green" if doc["pass"] else "bold red")

"""``surfvar export RUN_DIR --format grid-sag|codev-int|csv -o DIR``: a run's maps and worst
admissible errors as shop files (:mod:`surfvar.shop.export` does the work)."""
from __future__ import annotations

from typing import Optional

import typer

from .common import app, console, fmt, json_text


@app.command("export")
def export_cmd(
    run_dir: str = typer.Argument(..., help="A run directory of `surfvar analyze`."),
    fmt_: str = typer.Option(..., "--format", help="grid-sag (Zemax Grid Sag .DAT, and the .zmx with the worst "
                             "error attached), codev-int (CODE V INT, and the .seq with it), or csv."),
    out: str = typer.Option(..., "-o", "--output", help="Folder to write the files into (created if needed)."),
    band: Optional[str] = typer.Option(None, "--band", help="One band LO:HI of the run (default: every band)."),
    surface: Optional[str] = typer.Option(None, "--surface", help="The analyzed surface (index or label); "
                                          "refused when it is not the run's."),
    attach: str = typer.Option("worst", "--attach", help="The map attached to the exported prescription: worst "
                               "(the worst error of the field deciding the band's worst PV), upper, lower, "
                               "worst_f<i>, or none."),
    check: bool = typer.Option(True, "--check/--no-check", help="Re-import the exported prescription and "
                               "trace it against surfvar's own evaluation (grid-sag, codev-int)."),
    as_json: bool = typer.Option(False, "--json", help="Print the manifest (export.yaml) as JSON."),
):
    """Write each band's upper and lower maps and each field's worst admissible error for
    OpticStudio, CODE V or a shop; headers state W, band, class, alignment, units, frame, sign."""
    from pathlib import Path

    import os

    from ..errors import InputError
    from ..shop.export import FORMATS, export_run

    if fmt_ not in FORMATS:
        raise InputError(f"--format {fmt_!r}: expected one of {', '.join(FORMATS)}")
    if not Path(run_dir).is_dir():
        raise InputError(f"{run_dir}: no such run directory")
    o = Path(out)
    if o.exists() and not o.is_dir():
        raise InputError(f"-o {o}: exists and is not a folder")
    try:
        o.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"-o {o}: cannot create the folder ({exc.strerror or exc})") from None
    if not os.access(o, os.W_OK | os.X_OK):
        raise InputError(f"-o {o}: the folder is not writable")
    err = console(stderr=True)
    progress = None if as_json else (lambda msg: err.print(f"[dim]{msg}[/dim]", highlight=False))
    manifest = export_run(run_dir, out, fmt_, band=band, surface=surface, check=check, attach=attach,
                          progress=progress)
    if as_json:
        typer.echo(json_text(manifest))
        return
    from rich.table import Table

    con = console()
    t = Table("band", "map", "file", "PV (µm)", "grid", "interp. (λ OPL)")
    for b in manifest["bands"]:
        g = b.get("grid", {})
        gtxt = f"{g.get('nx')}×{g.get('ny')}, {fmt(g.get('dx_mm'), '.3g')} mm" if g else "-"
        itxt = fmt(g.get("max_error_with_quantization_opl_waves", g.get("max_interpolation_error_opl_waves")), ".1e") \
            if g else "-"
        if not b.get("files"):
            t.add_row(b["band"], "-", b.get("note", ""), "", "", "")
        for f in b.get("files", []):
            t.add_row(b["band"], f["map"], f["path"], fmt(f.get("pv_um"), ".4g"), gtxt, itxt)
        p = b.get("prescription")
        if p:
            pg = p["grid"]
            t.add_row(b["band"], p["map"] + " attached", f"{p['path']} + {p['grid_file']}", "",
                      f"{pg['nx']}×{pg['ny']}, {fmt(pg['dx_mm'], '.3g')} mm",
                      fmt(pg.get("max_interpolation_error_opl_waves"), ".1e"))
    con.print(t)
    for b in manifest["bands"]:
        c = (b.get("prescription") or {}).get("check")
        if c:
            con.print(f"band {b['band']}: {b['prescription']['path']} re-imported and traced: PV differs from "
                      f"surfvar's own evaluation by at most {c['max_abs_difference_waves']:.2e} λ over "
                      f"{len(c['pv_own_waves'])} fields (fixed nominal reference spheres)"
                      + (f", {c['lost_rays']} rays lost" if c["lost_rays"] else ""))
    con.print(f"files in {out}/ (export.yaml lists them); sign: {manifest['sign']}")

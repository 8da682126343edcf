"""``surfvar compare SYSTEM ZEMAX_EXPORT...``: re-trace OpticStudio exports and tabulate the differences.

The library is :mod:`surfvar.compare`; this module only parses options and renders tables.
"""
from __future__ import annotations

from typing import List, Optional

import typer

from .common import app, console, fmt, json_text

#: exit status when an export was made from another system (wavelength, field, surface count,
#: image point or wavefront far from any inaccuracy: surfvar.compare.check_match)
EXIT_MISMATCH = 3


def _tup(v) -> str:
    """A coordinate tuple as "x, y[, z]"."""
    return ", ".join(fmt(float(x), ".10g") for x in v)


@app.command("compare")
def compare_cmd(
    system: str = typer.Argument(..., help="Prescription (e.g. a batoid YAML such as LSST_g_500.yaml) or sample name."),
    exports: List[str] = typer.Argument(..., help="OpticStudio text exports: Ray Trace Data, Wavefront Map "
                                        "or Zernike Standard Coefficient listings."),
    convention: Optional[str] = typer.Option(None, "--convention", help="Frame/pupil/surface mapping: a built-in "
                                             "name (hsc, lsst, comcam, decam, cbp) or a convention file (YAML, "
                                             "docs/zemax-conventions.md); default: the built-in matching the "
                                             "export's lens file."),
    stride: int = typer.Option(1, "--stride", min=1, help="Use every N-th row and column of wavefront maps."),
    obscurations: str = typer.Option("drop-unsupported", "--obscurations", help="For batoid YAML systems: "
                                     "strict, drop-unsupported or none. Ray traces and maps are traced "
                                     "without apertures; a Zernike listing without a map uses them."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
):
    """Trace what each OpticStudio export describes and print the differences (surfvar − Zemax).

    Exit status 3 when an export was made from another system (wavelength, field, surface count,
    image point or wavefront far off), 0 otherwise.
    """
    from pathlib import Path

    from .. import compare as cmp
    from ..importing import detect
    from ..samples import resolve

    path = resolve(system)
    opts = {}
    batoid = Path(path).exists() and detect(path, kind="system").name == "batoid"
    if batoid:
        opts["obscurations"] = obscurations
    from .. import load

    sysm = load(path, **opts)
    # a batoid file states no wavelength (one is assumed), so the export's is no evidence there
    results = cmp.compare_files(sysm, exports, convention=convention, stride=stride, check_wavelength=not batoid)
    bad = [r for r in results if r.mismatch]
    if as_json:
        typer.echo(json_text({"system": sysm.name, "results": [r.to_json() for r in results],
                              "mismatch": bool(bad)}))
        if bad:
            raise typer.Exit(EXIT_MISMATCH)
        return
    from rich.table import Table

    con = console()
    for r in results:
        if isinstance(r, cmp.RayTraceComparison):
            con.print(f"[bold]{Path(r.source).name}[/bold]  ray trace, convention: {r.convention.name}")
            for i, ray in enumerate(r.rays):
                launch = (f"field ({_tup(ray['field_deg'])}) deg, stop {ray['stop']} at ({_tup(ray['pupil'])})"
                          if "field_deg" in ray else
                          f"from ({_tup(ray['start_mm'])}) mm along ({_tup(ray['direction'])})")
                con.print(f"  ray {i + 1}: Hx {ray['hx']:g} Hy {ray['hy']:g} Px {ray['px']:g} Py {ray['py']:g}, "
                          f"{ray['wavelength_um']:g} µm -> {launch}")
            t = Table("ray", "Zemax surf", "surface", "dx mm", "dy mm", "dz mm", "dl", "dm", "dn", "sign",
                      "d|path| mm")
            for row in r.rows:
                diffs = (*row.d_position, *row.d_direction)
                t.add_row(str(row.ray + 1), str(row.zemax_surface), row.label,
                          *(fmt(v, ".2e", inf=False) for v in diffs), f"{row.sign:+.0f}",
                          fmt(row.d_path, ".2e", inf=False))
            con.print(t)
            dxyz, dcos, dpath = (fmt(v, ".2e", inf=False)
                                 for v in (r.max_position_error, r.max_direction_error, r.max_path_error))
            con.print(f"  max |d xyz| {dxyz} mm, max |d cosine| {dcos}, max |d path| {dpath} mm; not compared "
                      f"(no counterpart): Zemax surfaces {', '.join(map(str, r.unmatched)) or 'none'}")
        else:
            j = r.to_json()
            kind = "wavefront map" if j["kind"] == "wavefront" else "Zernike listing"
            extra = f", {j['n_points']} points" + (f" ({j['domain']})" if "domain" in j else
                                                   f", tilt removed: {j['tilt_removed']}")
            con.print(f"[bold]{Path(r.source).name}[/bold]  {kind}, field ({_tup(j['field_deg'])}) deg, "
                      f"{j['wavelength_um']:g} µm{extra}")
            t = Table("j", "Zemax", "surfvar", "diff")
            for z in j["zernike"]:
                t.add_row(str(z["j"]), f"{z['zemax']:.5f}", f"{z['surfvar']:.5f}", f"{z['diff']:+.5f}")
            con.print(t)
            s = Table("quantity (waves)", "Zemax", "surfvar", "diff %")
            for k, v in j["zemax"].items():
                if not isinstance(v, (int, float)) or k not in j["surfvar"]:
                    continue
                sv = j["surfvar"][k]
                s.add_row(k, f"{v:.5f}", f"{sv:.5f}", f"{100 * (sv - v) / v:+.3f}" if v else "-")
            con.print(s)
            line = f"  max |d Z_j|, j >= 4: {j['max_d_zernike_j4']:.2e} waves"
            if "max_d_zernike_j11" in j:
                line += f"; j >= 11: {j['max_d_zernike_j11']:.2e}"
            if "pointwise_rms_waves" in j:
                line += (f"; pointwise difference RMS {j['pointwise_rms_waves']:.2e}, max "
                         f"{j['pointwise_max_waves']:.2e} waves")
            con.print(line)
    if bad:
        from rich.markup import escape

        err = console(stderr=True, soft_wrap=True)
        for r in bad:
            for why in r.mismatch:
                err.print(f"[red]mismatch:[/red] {escape(Path(r.source).name)}: {escape(why)}")
        err.print(f"[red]error:[/red] {len(bad)} of {len(results)} export(s) describe another system than "
                  f"{escape(str(system))} (the differences above are not inaccuracies); exit status {EXIT_MISMATCH}")
        raise typer.Exit(EXIT_MISMATCH)

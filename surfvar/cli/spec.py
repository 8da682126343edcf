"""``surfvar spec RUN_DIR``: the specification sheet of a run (spec.html, spec.md)."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import InputError
from .common import app


@app.command("spec")
def spec_cmd(
    run: Path = typer.Argument(..., help="Run directory written by `surfvar analyze`."),
    band: Optional[str] = typer.Option(None, "--band", help="Only this band LO:HI (default: every band)."),
    test_wavelength: float = typer.Option(0.6328, "--test-wavelength",
                                          help="Interferometer wavelength (µm) the ISO 10110-5 callout is quoted at."),
):
    """Write RUN_DIR/spec.html and spec.md: the specification sheet a shop works to (printable on A4)."""
    from ..plots.spec import spec_sheet

    if not run.is_dir():
        raise InputError(f"{run}: not a run directory")
    if not test_wavelength > 0:
        raise InputError(f"--test-wavelength {test_wavelength:g}: expected a positive wavelength in µm")
    out = spec_sheet(run, band, test_wavelength)
    typer.echo(f"specification: {out['html']}")
    typer.echo(f"specification (Markdown): {out['md']}")
    typer.echo(f"figure: {out['figure']}")

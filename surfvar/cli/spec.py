"""``surfvar spec RUN_DIR``: the specification sheet of a run (spec.html, spec.md)."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import app


@app.command("spec")
def spec_cmd(
    run: Path = typer.Argument(..., help="Run directory written by `surfvar analyze`."),
    band: Optional[str] = typer.Option(None, "--band", help="Only this band LO:HI (default: every band)."),
):
    """Write RUN_DIR/spec.html and spec.md: the specification sheet a shop works to (printable on A4)."""
    raise NotImplementedError

"""The ``surfvar`` command line (typer). Thin commands: parse, call the library, render.

Files:

- ``common``      the typer ``app``, ``console()``, ``fmt`` (the one number formatter),
                  ``ProgressBars`` / ``ProgressLines`` (progress on and off a terminal),
                  ``load_system``, the output-path checks, ``main``
- ``trace``       ``surfvar trace``: real-ray trace of a prescription
- ``plugins``     ``surfvar plugins``: the registered importers, bases and solvers
- ``analyze``     ``surfvar analyze``: tolerance bands of one surface (and ``sweep_bands``)
- ``invert``      ``surfvar invert``: the prescribed-wavefront problem by both methods
- ``report``      ``surfvar report``, and the figure and report.html writers ``analyze``,
                  ``montecarlo`` and ``invert`` call
- ``montecarlo``  ``surfvar montecarlo``: the Monte Carlo check of a run directory
- ``compare``     ``surfvar compare``: OpticStudio exports re-traced and tabulated
- ``export``      ``surfvar export``: a run's maps and worst errors as Grid Sag / CODE V INT / CSV
- ``check``       ``surfvar check``: a measured map against a run (exit 0 pass, 4 fail)
- ``spec``        ``surfvar spec``: the specification sheet of a run (spec.html, spec.md)
- ``import_``     ``surfvar import`` (``import`` is a Python keyword)
- ``__main__``    ``python -m surfvar.cli``

Each command module registers its command with ``@app.command`` when it is imported; the
imports below fix the order ``surfvar --help`` lists them in (command modules import each other
only inside functions). The library writes every run file; a command prints and draws.

Errors a user can fix (:class:`~surfvar.errors.SurfvarError`) print one red line on stderr and
exit non-zero (2 for unreadable input or an unwritable output path, 1 otherwise); no traceback.
``analyze`` exits 3 when it wrote every result but some band is not to be trusted, and 130 on
Ctrl-C after saying what was kept. Progress bars appear when stderr is a terminal; off a
terminal long work prints one plain line per finished block (``ProgressLines``).
"""
from __future__ import annotations

from .common import app, console, fmt, main

from . import trace, plugins, analyze, invert, report, montecarlo, compare, export, check, spec, import_  # noqa: E402,F401

__all__ = ["app", "console", "fmt", "main"]

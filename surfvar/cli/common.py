"""What every command shares: the typer app, the consoles, the number formatter, the progress
bars (on a terminal) and lines (off one), loading a SYSTEM argument, checking output paths before
any work, and :func:`main`.

Errors a user can fix (:class:`~surfvar.errors.SurfvarError`) print one red line on stderr and
exit non-zero (2 for unreadable input or an unwritable output path, 1 otherwise); no traceback.

``--json`` output of every command goes through :func:`json_text`: standard JSON (RFC 8259) that
strict parsers accept. JSON has no infinity or NaN, so a value that is not finite is written as
``null`` (an unbounded band edge such as the ``hi`` of a band ``0:inf``, a quantity that could not
be measured); the YAML run files keep ``.inf`` / ``.nan``.
"""
from __future__ import annotations

import json
import math
import shutil
import sys
from typing import Callable, List, Optional

import typer

from ..errors import InputError, SurfvarError

__all__ = ["app", "console", "fmt", "json_text", "ProgressBars", "ProgressLines", "duration", "GLASS_FALLBACK_HELP",
           "GLASS_SUBSTITUTE_HELP", "load_system", "main", "ensure_run_dir", "check_output_file", "write_error",
           "wavelength_option"]

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Freeform-optics surface tolerancing: import, trace, analyze, verify.")

GLASS_FALLBACK_HELP = "none | model: the nd/vd of a Zemax GLAS line for an unknown glass (noted)."
GLASS_SUBSTITUTE_HELP = "none | successor | other-catalog | both: replace a glass no source has (noted)."


def console(stderr: bool = False, min_width: int = 100, soft_wrap: bool = False):
    """A rich console without syntax highlighting, at least ``min_width`` columns wide so that a
    table piped to a file or a narrow terminal keeps whole rows. ``soft_wrap=True`` never wraps
    a line (for one-line messages)."""
    from rich.console import Console

    width = max(min_width, shutil.get_terminal_size((120, 40)).columns)
    return Console(stderr=stderr, highlight=False, soft_wrap=soft_wrap, width=width)


def fmt(v, spec: str = ".6g", *, inf: bool = True) -> str:
    """A number for a table cell or a message: ``format(v, spec)``.

    "-" for a missing value (None or NaN); ±inf as "inf" / "-inf", or as "-" with ``inf=False``
    (for columns where an infinite value only means "not measured"); a non-number as ``str(v)``.
    """
    if v is None:
        return "-"
    try:
        finite = math.isfinite(v)
    except TypeError:
        return str(v)
    if not finite:
        if inf and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return "-"
    return format(v, spec)


def _json_ready(o):
    """``o`` with numpy values as Python ones, non-finite floats as None, paths and other objects
    as strings, tuples and sets as lists."""
    if o is None or isinstance(o, (bool, str)):
        return o
    if isinstance(o, int):
        return int(o)
    if isinstance(o, float):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, dict):
        return {_json_key(k): _json_ready(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_ready(v) for v in o]
    if isinstance(o, (set, frozenset)):
        return [_json_ready(v) for v in sorted(o, key=str)]
    tolist = getattr(o, "tolist", None)       # numpy arrays and scalars
    if callable(tolist):
        return _json_ready(tolist())
    return str(o)


def _json_key(k) -> str:
    if isinstance(k, str):
        return k
    if isinstance(k, float) and not math.isfinite(k):
        return "nan" if k != k else ("inf" if k > 0 else "-inf")
    k = getattr(k, "item", lambda: k)()
    return json.dumps(k) if isinstance(k, (bool, int, float)) or k is None else str(k)


def json_text(obj, indent: int = 2) -> str:
    """``obj`` as standard JSON for ``--json``: non-finite numbers become ``null`` (see the module
    docstring); numpy values, paths and tuples are converted. The one JSON writer of the CLI."""
    return json.dumps(_json_ready(obj), indent=indent, allow_nan=False)


class ProgressBars:
    """Progress of a long library call: one rich bar per label on stderr when stderr is a terminal;
    otherwise inert (nothing is printed, and :meth:`callback` hands the library no callback).

    ``columns`` are shown after the label and the bar: a rich format string such as
    ``"iter {task.completed:.0f}"``, or one of ``"done/total"``, ``"elapsed"``, ``"remaining"``.
    ``fields`` are the initial values of the custom fields those strings use.
    """

    def __init__(self, enabled: bool, columns=(), fields: Optional[dict] = None):
        self.active = bool(enabled) and sys.stderr.isatty()
        self._fields = dict(fields or {})
        self._tasks: dict = {}
        self._progress = None
        if self.active:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            named = {"done/total": MofNCompleteColumn, "elapsed": TimeElapsedColumn, "remaining": TimeRemainingColumn}
            cols = [named[c]() if c in named else TextColumn(c) for c in columns]
            self._progress = Progress(TextColumn("{task.description}"), BarColumn(), *cols,
                                      console=console(stderr=True), transient=False)

    def __enter__(self):
        if self._progress is not None:
            self._progress.__enter__()
        return self

    def __exit__(self, *exc):
        if self._progress is not None:
            return self._progress.__exit__(*exc)
        return None

    def callback(self, fn: Callable) -> Optional[Callable]:
        """``fn`` when the bars are shown, else None (the library then skips its progress reports)."""
        return fn if self.active else None

    def update(self, label: str, **values) -> None:
        """Set ``completed``, ``total`` or custom fields of the bar ``label`` (created on first use)."""
        if self._progress is None:
            return
        if label not in self._tasks:
            self._tasks[label] = self._progress.add_task(label, total=values.get("total"), **self._fields)
        self._progress.update(self._tasks[label], **values)

    def print(self, text: str) -> None:
        """A line above the bars (on a terminal only; off a terminal see :class:`ProgressLines`)."""
        if self._progress is not None:
            self._progress.console.print(text, markup=False, highlight=False)

    def restart(self, label: str, total) -> None:
        """Start the bar ``label`` again from zero (one bar reused for successive passes)."""
        if self._progress is not None and label in self._tasks:
            self._progress.reset(self._tasks[label], total=total)


class ProgressLines:
    """Progress of long work off a terminal (CI logs, pipes): one plain line per finished block
    of work on stderr, flushed at once; inert on a terminal (the bars show it there) or when
    disabled."""

    def __init__(self, enabled: bool):
        self.active = bool(enabled) and not sys.stderr.isatty()

    def __call__(self, text: str) -> None:
        if self.active:
            sys.stderr.write(text.rstrip("\n") + "\n")
            sys.stderr.flush()


def duration(seconds: float) -> str:
    """A duration for a progress line: ``42 s``, ``12 min``, ``1.5 h``."""
    if not math.isfinite(seconds):
        return "?"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def load_system(ref: str, glass_catalogs=(), glass_fallback: str = "none", glass_substitute: str = "none"):
    """Load a SYSTEM for a command; importer notes about substituted glasses and other warnings
    (notes starting "WARNING: ") go to stderr."""
    from ..importing import load as load_file
    from ..samples import resolve

    opts = {"glass_catalogs": tuple(glass_catalogs)} if glass_catalogs else {}
    if glass_fallback != "none":
        opts["glass_fallback"] = glass_fallback
    if glass_substitute and glass_substitute.strip().lower() != "none":
        opts["glass_substitute"] = glass_substitute
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        imp = load_file(resolve(ref), kind="system", **opts)
    if imp.system is None:
        raise InputError(f"{ref}: holds no optical system")
    shown = [n for n in imp.notes if n.startswith(("GLASS FALLBACK", "GLASS SUBSTITUTION", "glass substitution:",
                                                   "WARNING: "))]
    details = [n for n in shown if n.startswith("glass substitution:")]
    heads = [n for n in shown if n.startswith("GLASS SUBSTITUTION")]
    if details and heads:
        # one warning: the summary, then what each replacement is (nd/vd of both, the source)
        rest = [n for n in shown if n not in details and n not in heads]
        shown = [heads[0] + " — " + "; ".join(d.removeprefix("glass substitution: ") for d in details)] + rest
    from rich.markup import escape

    err = console(stderr=True, soft_wrap=True)
    for note in shown:
        err.print(f"[yellow]warning:[/yellow] {escape(note.removeprefix('WARNING: '))}", markup=True, highlight=False)
    # a Python warning an importer raised is printed once, as a line like the others, unless a
    # note above already says it (the glass warnings repeat the importer's notes)
    said = " ".join(imp.notes)
    for w in caught:
        msg = str(w.message)
        core = msg.split(": ", 1)[-1]
        if core in said or msg in said or any(core.startswith(n[:40]) for n in imp.notes if len(n) >= 40):
            continue
        err.print(f"[yellow]warning:[/yellow] {escape(msg)}", markup=True, highlight=False)
    return imp.system


def write_error(path, exc: OSError, what: str = "file") -> InputError:
    """An OSError met while writing ``path`` as a one-line InputError (no traceback)."""
    from pathlib import Path

    reason = exc.strerror or type(exc).__name__
    parent = Path(path).parent
    return InputError(f"{path}: cannot write the {what} into {parent}/ ({reason})")


def check_output_file(path, option: str = "-o") -> None:
    """Refuse, before any work, an output file that cannot be written: an existing directory,
    a missing parent folder, or a parent that is not a writable folder."""
    import os
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{option} {p}: is a directory; give a file name (e.g. {p / 'system.yaml'})")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise InputError(f"{option} {p}: the folder {parent} does not exist")
    if not parent.is_dir():
        raise InputError(f"{option} {p}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option} {p}: the folder {parent} is not writable")


def ensure_run_dir(path, option: str = "-o") -> None:
    """Create the run directory ``path`` (and its parents) before any work, or refuse it in one
    line: an existing file, a parent that is a file, or a folder that cannot be created or
    written."""
    import os
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{option} {p}: exists and is not a directory; a run directory is a folder "
                         "(give a new or existing folder)")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{option} {p}: cannot create the run directory ({exc.strerror or exc})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"{option} {p}: the run directory is not writable")


def wavelength_option(value: Optional[float]) -> Optional[float]:
    """Typer callback of ``--wavelength``: None, or a positive finite number of µm."""
    if value is None:
        return None
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"--wavelength {value:g}: expected a positive wavelength in µm (e.g. 0.5876)")
    return value


def main(argv: Optional[List[str]] = None) -> None:
    """Entry point: run the app, turning SurfvarError into one red line and an exit code."""
    try:
        app(args=argv)
    except SurfvarError as exc:
        from rich.markup import escape

        # one line, never wrapped, whatever the terminal width
        console(stderr=True, soft_wrap=True).print(f"[red]error:[/red] {escape(str(exc))}")
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        console(stderr=True).print("[yellow]interrupted[/yellow]")
        sys.exit(130)

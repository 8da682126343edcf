"""The run directory: every file and folder that ``surfvar analyze``, ``surfvar montecarlo`` and
``surfvar report`` write or read, named in this one place.

Layout (all files written atomically)::

    RUN_DIR/summary.yaml                       inputs, provenance, per band and side numbers
    RUN_DIR/system.yaml                        the analyzed system, when the API got an object (no file)
    RUN_DIR/bands/<key>.yaml                   one finished band (what a resumed analysis reuses)
    RUN_DIR/maps/<key>.csv                     x_mm, y_mm, upper_um, lower_um, variation_um on a grid
    RUN_DIR/forward/<key>.csv                  field_x, field_y, side, pv_waves, rms_waves
    RUN_DIR/sweep.csv                          one row per band (variation RMS vs SlopeRMS)
    RUN_DIR/montecarlo.yaml                    the Monte Carlo results (all bands, traditional σ_90)
    RUN_DIR/montecarlo/<key>_trials.csv        one row per envelope trial
    RUN_DIR/montecarlo/<key>_state.yaml        what a resumed Monte Carlo checks
    RUN_DIR/montecarlo/traditional_trials.csv       the traditional trials at σ_90
    RUN_DIR/montecarlo/traditional_evaluations.csv  every σ evaluated (reused on resume)
    RUN_DIR/montecarlo/traditional_state.yaml
    RUN_DIR/figures/*.png                      figures (analyze, montecarlo and report write them)
    RUN_DIR/report.html                        the report page of ``surfvar report``

``<key>`` is a band's :attr:`~surfvar.analysis.bands.Band.key` (``slope_0_2``, ...). A prescribed-
wavefront run (``surfvar invert -o DIR``) is another kind of directory: ``invert.yaml`` and
``invert_maps.csv``.

Names taken from a prescription (its Zemax ``NAME`` or CODE V ``TITLE``) become folder and file
names only through :func:`safe_name`, the one place that turns text into a path component:
``runs/<safe_name(system)>-s<K>`` is the default run directory (:func:`default_run_dir`). Every
path :class:`RunDir` builds stays inside its root.
"""
from __future__ import annotations

import hashlib
import re
import unicodedata
from pathlib import Path

from ..errors import InputError

__all__ = ["RunDir", "system_hash", "safe_name", "default_run_dir", "SUMMARY", "MONTECARLO_YAML", "REPORT",
           "INVERT_YAML", "INVERT_MAPS"]

SUMMARY = "summary.yaml"
BANDS = "bands"
MAPS = "maps"
FORWARD = "forward"
SWEEP = "sweep.csv"
FIGURES = "figures"
REPORT = "report.html"
MONTECARLO_YAML = "montecarlo.yaml"
MONTECARLO = "montecarlo"
TRADITIONAL = "traditional"
INVERT_YAML = "invert.yaml"
INVERT_MAPS = "invert_maps.csv"


#: Longest name :func:`safe_name` returns (room for suffixes within common 255-byte limits).
SAFE_NAME_MAX = 80
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
_WINDOWS_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)),
                     *(f"LPT{i}" for i in range(1, 10))}


def safe_name(text, fallback: str = "system") -> str:
    """A single, portable path component made from ``text`` (a system's name, a file stem).

    Letters are folded to ASCII where they have an ASCII form (``é`` → ``e``); every run of other
    characters — path separators, ``..``, spaces, control characters, quotes — becomes one ``_``;
    leading and trailing ``.``, ``_`` and ``-`` are dropped (no hidden files, no ``..``, no option-
    like names), Windows device names (``CON``, ``NUL``, ...) get a trailing ``_``, and the result
    is cut to :data:`SAFE_NAME_MAX` characters. Empty results give ``fallback``. So ``"f/5"`` →
    ``"f_5"``, ``"../../x"`` → ``"x"``, ``"/etc/passwd"`` → ``"etc_passwd"``.
    """
    t = unicodedata.normalize("NFKD", str(text or "")).encode("ascii", "ignore").decode("ascii")
    t = _UNSAFE.sub("_", t)
    t = re.sub(r"_*\.{2,}_*", ".", t)            # no '..' inside either
    t = t.strip("._-")[:SAFE_NAME_MAX].rstrip("._-")
    if not t:
        t = safe_name(fallback, "system") if fallback != text and fallback else "system"
    if t.split(".")[0].upper() in _WINDOWS_RESERVED:
        t += "_"
    return t


def default_run_dir(system, source: str = "", surface: int | None = None, base="runs") -> Path:
    """``base/<safe_name(name)>-s<surface>``: the run directory ``surfvar analyze`` uses without
    ``-o`` (the name: the system's, else the stem of ``source``)."""
    name = safe_name(getattr(system, "name", "") or Path(str(source)).stem)
    return Path(base) / (name if surface is None else f"{name}-s{int(surface)}")


def _component(name: str, what: str) -> str:
    """``name`` if it is one safe path component (what RunDir joins under its root)."""
    n = str(name)
    if not n or n != safe_name(n, fallback="") or n.startswith("."):
        raise InputError(f"{what} {name!r} is not a plain file name (letters, digits, '.', '_', '-')")
    return n


def system_hash(system) -> str:
    """SHA-256 (hex) of the system's native YAML: what ``summary.yaml`` records as
    ``inputs.system_sha256`` and what a later Monte Carlo checks the reloaded system against."""
    from ..native import dumps

    return hashlib.sha256(dumps(system).encode()).hexdigest()


class RunDir:
    """The paths of one run directory (nothing is created or read by constructing it)."""

    def __init__(self, root):
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RunDir({str(self.root)!r})"

    def relative(self, path) -> str:
        """``path`` relative to the run directory, with forward slashes (as the YAML files record
        it); a path outside it is returned as given."""
        p = Path(path)
        return p.relative_to(self.root).as_posix() if p.is_relative_to(self.root) else str(path)

    # --- the analysis ------------------------------------------------------------------------
    @property
    def summary(self) -> Path:
        return self.root / SUMMARY

    @property
    def system(self) -> Path:
        """``system.yaml``: the analyzed system in native YAML, written when
        :func:`surfvar.analyze` was given an OpticalSystem object rather than a file."""
        return self.root / "system.yaml"

    def band(self, key: str) -> Path:
        return self.root / BANDS / f"{_component(key, 'band key')}.yaml"

    def map_csv(self, key: str) -> Path:
        return self.root / MAPS / f"{_component(key, 'band key')}.csv"

    def map_csvs(self) -> list[Path]:
        return sorted((self.root / MAPS).glob("*.csv"))

    def forward_csv(self, key: str) -> Path:
        return self.root / FORWARD / f"{_component(key, 'band key')}.csv"

    @property
    def sweep(self) -> Path:
        return self.root / SWEEP

    def read_summary(self) -> dict:
        """The parsed ``summary.yaml``; InputError naming the file when it is missing or not YAML."""
        import yaml

        p = self.summary
        if not p.is_file():
            raise InputError(f"{self.root}: no {SUMMARY} (not a surfvar analysis run directory)")
        try:
            # libyaml's parser where PyYAML has it (the same safe constructor, ~8x faster on the
            # megabytes of a guaranteed run's summary)
            return yaml.load(p.read_text(encoding="utf-8"), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        except yaml.YAMLError as exc:
            raise InputError(f"{p}: not readable YAML ({exc})") from None

    # --- the Monte Carlo ---------------------------------------------------------------------
    @property
    def montecarlo_yaml(self) -> Path:
        return self.root / MONTECARLO_YAML

    @property
    def montecarlo(self) -> Path:
        return self.root / MONTECARLO

    def trials_csv(self, key: str) -> Path:
        """The per-trial CSV of a band (``key``) or, with ``key="traditional"``, of the
        traditional tolerance at σ_90."""
        return self.montecarlo / f"{_component(key, 'trials key')}_trials.csv"

    def trials_state(self, key: str) -> Path:
        return self.montecarlo / f"{_component(key, 'trials key')}_state.yaml"

    @property
    def traditional_trials(self) -> Path:
        return self.trials_csv(TRADITIONAL)

    @property
    def traditional_evaluations(self) -> Path:
        return self.montecarlo / f"{TRADITIONAL}_evaluations.csv"

    @property
    def traditional_state(self) -> Path:
        return self.trials_state(TRADITIONAL)

    # --- figures and the report --------------------------------------------------------------
    @property
    def figures(self) -> Path:
        return self.root / FIGURES

    def figure(self, name: str) -> Path:
        """``figures/<name>.png``."""
        return self.figures / f"{_component(name, 'figure name')}.png"

    def variation_figure(self, key: str) -> Path:
        return self.figure(f"variation_{key}")

    @property
    def sweep_figure(self) -> Path:
        return self.figure("sweep")

    def trials_figure(self, key: str) -> Path:
        """The PV histograms of ``trials_csv(key)``."""
        return self.figure(f"{key}_trials")

    def compare_figure(self, key: str) -> Path:
        """A band's trials against the traditional ones."""
        return self.figure(f"{key}_vs_{TRADITIONAL}")

    @property
    def report(self) -> Path:
        return self.root / REPORT

    # --- a prescribed-wavefront run ----------------------------------------------------------
    @property
    def invert_yaml(self) -> Path:
        return self.root / INVERT_YAML

    @property
    def invert_maps(self) -> Path:
        return self.root / INVERT_MAPS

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
    RUN_DIR/montecarlo/worst_errors.yaml       ``--sampler worst``: the analysis's worst errors re-traced
    RUN_DIR/montecarlo/<key>_worst.csv         one row per re-traced worst error of a band
    RUN_DIR/figures/*.png                      figures (analyze, montecarlo and report write them; names:
                                               SYSTEM_FIGURES, BAND_FIGURES, MONTECARLO_FIGURES, RUN_FIGURES)
    RUN_DIR/report.html                        the report page of ``surfvar report``
    RUN_DIR/check/<map>_<key>.png              the figure of ``surfvar check`` for a measured map
    RUN_DIR/spec.html, spec.md                 the specification sheet (``surfvar spec``)
    RUN_DIR/figures/spec_frame.png             its figure (local frame, footprint, aperture)

``<key>`` is a band's :attr:`~surfvar.analysis.bands.Band.key` (``slope_0_2``, ...). A prescribed-
wavefront run (``surfvar invert -o DIR``) is another kind of directory: ``invert.yaml``,
``invert_maps.csv``, ``invert_surface.csv`` and ``figures/invert_maps.png``.

One run per folder: a folder holds the files of one analysis (one inputs hash and band list). When
``surfvar analyze`` writes into a folder that held another run, :meth:`RunDir.stale_files` names
every file of this schema that does not belong to the new one (bands, maps, forward checks and
figures of bands it does not have; with other inputs also the finished bands of those inputs, the
Monte Carlo and its figures), and the analysis removes them after writing its own. Files that are
not of the schema (a user's notes) are never touched. ``bands/`` keeps, as a resume cache, the
finished bands of the *same* inputs that the current band list leaves out (summary.yaml lists the
run's bands; ``surfvar report`` reads only those).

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
           "INVERT_YAML", "INVERT_MAPS", "SYSTEM_FIGURES", "BAND_FIGURES", "MONTECARLO_FIGURES", "RUN_FIGURES"]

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
WORST_ERRORS_YAML = "worst_errors.yaml"
INVERT_YAML = "invert.yaml"
INVERT_MAPS = "invert_maps.csv"
INVERT_SURFACE = "invert_surface.csv"

#: figures of the run's system (drawn by ``surfvar report`` whatever the bands)
SYSTEM_FIGURES = ("layout", "footprint", "nominal_field_rms", "sense")
#: figures of one band (``{key}``: its Band.key)
BAND_FIGURES = ("variation_{key}", "zernike_{key}", "forward_{key}")
#: the Monte Carlo's figures of one band
MONTECARLO_FIGURES = ("{key}_trials", "{key}_vs_traditional")
#: figures of the whole run
RUN_FIGURES = ("sweep", "traditional_trials")
_KEY = r"(?:slope|frequency)_[0-9p.e+-]+_(?:[0-9p.e+-]+|inf)"

CHECK = "check"
SPEC_HTML = "spec.html"
SPEC_MD = "spec.md"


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


def _band_inputs_hash(path: Path) -> str | None:
    """The ``inputs_hash`` of a band file, read from its top-level line (a band file embeds its map
    and is large: parsing the whole YAML for one key would cost seconds per band); None when the
    file is unreadable or has none."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:
        return None
    m = re.search(r"^inputs_hash: ['\"]?([0-9a-f]+)['\"]?\s*$", text, re.M)
    return m.group(1) if m else None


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
    def worst_errors_yaml(self) -> Path:
        """``--sampler worst``: the analysis's stored worst errors re-traced (all bands)."""
        return self.montecarlo / WORST_ERRORS_YAML

    def worst_csv(self, key: str) -> Path:
        """``--sampler worst``: one row per re-traced worst error of band ``key``."""
        return self.montecarlo / f"{_component(key, 'band key')}_worst.csv"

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

    # --- one run per folder ------------------------------------------------------------------
    def band_figures(self, key: str) -> list[Path]:
        """The figures of one band (:data:`BAND_FIGURES`, :data:`MONTECARLO_FIGURES`)."""
        return [self.figure(n.format(key=key)) for n in BAND_FIGURES + MONTECARLO_FIGURES]

    def schema_figures(self) -> list[Path]:
        """Every PNG in ``figures/`` whose name is one of the schema's (system, band, Monte Carlo or
        run figures); other PNGs a user put there are not listed."""
        import re

        names = [re.escape(n) for n in SYSTEM_FIGURES + RUN_FIGURES]
        names += [re.escape(n).replace(re.escape("{key}"), _KEY) for n in BAND_FIGURES + MONTECARLO_FIGURES]
        pat = re.compile("(?:" + "|".join(names) + r")\.png")
        return sorted(p for p in self.figures.glob("*.png") if pat.fullmatch(p.name))

    def montecarlo_files(self) -> list[Path]:
        """montecarlo.yaml, every trial CSV, state and evaluation file of ``montecarlo/``, and the
        Monte Carlo figures (those that exist); not the files of ``--sampler worst``
        (:meth:`worst_files`)."""
        import re

        out = [self.montecarlo_yaml] if self.montecarlo_yaml.is_file() else []
        pat = re.compile(rf"(?:{_KEY}|{TRADITIONAL})_(?:trials\.csv|state\.yaml)|{TRADITIONAL}_evaluations\.csv")
        if self.montecarlo.is_dir():
            out += sorted(p for p in self.montecarlo.iterdir() if p.is_file() and pat.fullmatch(p.name))
        mc_fig = re.compile(rf"(?:{_KEY}_(?:trials|vs_{TRADITIONAL})|{TRADITIONAL}_trials)\.png")
        out += [p for p in self.schema_figures() if mc_fig.fullmatch(p.name)]
        return out

    def worst_files(self) -> list[Path]:
        """What ``surfvar montecarlo --sampler worst`` wrote: worst_errors.yaml and every band's
        ``<key>_worst.csv`` (those that exist)."""
        out = [self.worst_errors_yaml] if self.worst_errors_yaml.is_file() else []
        if self.montecarlo.is_dir():
            out += sorted(p for p in self.montecarlo.glob("*_worst.csv")
                          if p.is_file() and re.fullmatch(rf"{_KEY}_worst\.csv", p.name))
        return out

    def recorded_inputs_hash(self) -> str | None:
        """The inputs hash of the analysis that summary.yaml holds now (None: no readable summary)."""
        try:
            s = self.read_summary()
        except InputError:
            return None
        return ((s or {}).get("provenance") or {}).get("inputs_hash") if isinstance(s, dict) else None

    def stale_files(self, keys, inputs_hash: str, previous_hash: str | None = None) -> list[Path]:
        """The files of the schema that do not belong to the run of band ``keys`` and
        ``inputs_hash`` (what :func:`surfvar.analysis.tolerance.analyze` removes after writing).

        * ``bands/<k>.yaml`` of other inputs (or unreadable); those of the same inputs stay (resume cache);
        * ``maps/``, ``forward/`` and band figures of keys not in ``keys``;
        * ``sweep.png`` when the run has one band (the report draws it for two or more);
        * with other inputs than ``previous_hash`` (the summary.yaml found before writing) or a
          montecarlo.yaml made for other inputs: the Monte Carlo (montecarlo.yaml, ``montecarlo/``,
          its figures); likewise the worst errors re-traced (worst_errors.yaml and its CSVs) with
          other inputs or a worst_errors.yaml made for other inputs; with other inputs also every
          figure (the report redraws the current run's), the specification sheet (spec.html,
          spec.md, its figure) and ``check/``'s figures.
        """
        import yaml

        keys = set(keys)
        out: list[Path] = []
        bdir = self.root / BANDS
        if bdir.is_dir():
            for p in sorted(bdir.glob("*.yaml")):
                if not re.fullmatch(_KEY, p.stem):
                    continue
                h = _band_inputs_hash(p)
                if h != inputs_hash:
                    out.append(p)
        for sub in (MAPS, FORWARD):
            d = self.root / sub
            if d.is_dir():
                out += sorted(p for p in d.glob("*.csv") if re.fullmatch(_KEY, p.stem) and p.stem not in keys)
        figs = self.schema_figures()
        other_run = previous_hash is not None and previous_hash != inputs_hash

        def made_for(path: Path) -> str | None:
            """The analysis_inputs_hash a Monte Carlo file records (None: none recorded)."""
            if not path.is_file():
                return None
            try:
                return (yaml.safe_load(path.read_text(encoding="utf-8")) or {}).get("analysis_inputs_hash")
            except (OSError, yaml.YAMLError, AttributeError):
                return "unreadable"

        mc_hash = made_for(self.montecarlo_yaml)
        if other_run or (mc_hash is not None and mc_hash != inputs_hash):
            out += self.montecarlo_files()
        worst_hash = made_for(self.worst_errors_yaml)
        if other_run or (worst_hash is not None and worst_hash != inputs_hash):
            out += self.worst_files()
        if other_run:
            out += figs
            # what `surfvar check` and `surfvar spec` made from the other run's bands
            out += [q for q in (self.spec_html, self.spec_md, self.figure("spec_frame")) if q.is_file()]
            chk = self.root / CHECK
            if chk.is_dir():
                out += sorted(q for q in chk.glob("*.png") if q.is_file())
        else:
            mine = {p for k in keys for p in self.band_figures(k)}
            for p in figs:
                m = re.fullmatch(rf"(?:variation_|zernike_|forward_)?({_KEY})(?:_trials|_vs_{TRADITIONAL})?", p.stem)
                if m and p not in mine:
                    out.append(p)
            if len(keys) < 2 and self.sweep_figure.is_file():
                out.append(self.sweep_figure)
        seen: set = set()
        return [p for p in out if not (p in seen or seen.add(p))]

    # --- checking a measured part and the specification sheet -------------------------------
    def check_figure(self, name: str) -> Path:
        """``check/<name>.png``: the figure ``surfvar check`` draws for a measured map."""
        return self.root / CHECK / f"{_component(name, 'check figure name')}.png"

    @property
    def spec_html(self) -> Path:
        return self.root / SPEC_HTML

    @property
    def spec_md(self) -> Path:
        return self.root / SPEC_MD

    # --- a prescribed-wavefront run ----------------------------------------------------------
    @property
    def invert_yaml(self) -> Path:
        return self.root / INVERT_YAML

    @property
    def invert_maps(self) -> Path:
        return self.root / INVERT_MAPS

    @property
    def invert_surface(self) -> Path:
        """The surface errors the inversion recovered, on a grid over the footprint."""
        return self.root / INVERT_SURFACE

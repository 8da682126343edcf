"""The Monte Carlo's files in a run directory: reading the analysis (summary, system, band
surfaces), the per-trial CSV format, the state files that decide whether a run can resume, and an
earlier montecarlo.yaml.
"""
from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from ...errors import InputError
from .constants import REFERENCES


def load_run(run_dir) -> tuple[dict, object]:
    """``(summary, system)`` of a run directory; the system is loaded from ``inputs.source``
    and must hash to ``inputs.system_sha256``."""
    from ...importing import load_system
    from ...samples import resolve
    from ..rundir import RunDir, system_hash

    run = Path(run_dir)
    rd = RunDir(run)
    sp = rd.summary
    summary = rd.read_summary()
    if not isinstance(summary, dict) or summary.get("kind") != "tolerance-bands" or "inputs" not in summary:
        raise InputError(f"{sp}: not a tolerance-band run (kind {summary.get('kind') if isinstance(summary, dict) else None!r})")
    inputs = summary["inputs"]
    source = str(inputs.get("source") or "")
    if not source:
        raise InputError(f"{sp}: inputs.source is empty, so the system cannot be reloaded; re-run "
                         "`surfvar analyze` (it records the source path or sample name)")
    candidates = [source]
    if not Path(source).is_absolute():
        candidates += [str(run / source), str(run.parent / source)]
    system = None
    errors = []
    for c in candidates:
        try:
            system = load_system(resolve(c))
            break
        except InputError as exc:
            errors.append(str(exc))
    if system is None:
        raise InputError(f"{sp}: cannot load the analyzed system from inputs.source {source!r}: {errors[0]}")
    h = system_hash(system)
    recorded_name = inputs.get("system")
    if h != inputs.get("system_sha256") and recorded_name is not None and recorded_name != system.name:
        # a run made before untitled prescriptions were named after their file recorded the name blank
        renamed = system.with_changes(name=recorded_name)
        if system_hash(renamed) == inputs.get("system_sha256"):
            system, h = renamed, inputs["system_sha256"]
    if h != inputs.get("system_sha256"):
        raise InputError(f"{sp}: the system at {source!r} has changed since the analysis (sha256 {h[:12]}… "
                         f"!= recorded {str(inputs.get('system_sha256'))[:12]}…); re-run the analysis")
    return summary, system


def band_entries(run: Path, summary: dict, selection: Sequence[str] | None) -> list[dict]:
    """The bands of a run to test (all, or those named in ``selection`` as "LO:HI" in the run's
    band kind), each ``{"band", "summary", "upper", "lower"}`` with the band's upper and lower
    ErrorSurface dicts read from ``bands/<key>.yaml``."""
    import yaml

    from ..bands import Band, parse_band
    from ..rundir import RunDir

    kind = summary["inputs"].get("band_kind", "slope")
    entries = []
    for bd in summary.get("bands", []):
        b = Band.from_dict(bd["band"])
        entries.append((b, bd))
    if selection:
        want = []
        for text in selection:
            b = parse_band(text, kind)
            # by its range (the run's bands carry their class; the key names it)
            hit = [e for e in entries if e[0].key == b.key or (e[0].lo == b.lo and e[0].hi == b.hi)]
            if not hit:
                avail = ", ".join(f"{e[0].lo:g}:{e[0].hi:g}" for e in entries) or "none"
                raise InputError(f"{run}: band {text!r} ({kind}) is not in the run; bands analyzed: {avail}")
            want.append(hit[0])
        entries = want
    if not entries:
        raise InputError(f"{run}: summary.yaml lists no bands")
    out = []
    for b, bd in entries:
        p = RunDir(run).band(b.key)
        if not p.is_file():
            raise InputError(f"{run}: band {b.label} has no {p.relative_to(run)} (the band's surfaces)")
        d = yaml.load(p.read_text(encoding="utf-8"), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        es = d.get("error_surface") if isinstance(d, dict) else None
        sides = isinstance(es, dict) and "upper" in es and "lower" in es
        # an unbounded guaranteed band has no envelope, only the basis of its class
        if not isinstance(es, dict) or not (sides or (isinstance(es.get("basis"), dict)
                                                     and bool(bd.get("stats", {}).get("unbounded")))):
            raise InputError(f"{p}: no error_surface with upper and lower")
        out.append({"band": b, "summary": bd, "upper": es.get("upper"), "lower": es.get("lower"),
                    "error_surface": es, "file": d})
    return out


def csv_text(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    for r in rows:
        buf.write(",".join(repr(float(v)) if isinstance(v, (float, np.floating)) else str(int(v)) for v in r) + "\n")
    return buf.getvalue()


def trial_header(F: int) -> list[str]:
    return (["trial", "worst_pv_waves"] + [f"pv_f{i}" for i in range(F)]
            + ["sag_rms_um", "slope_urad", "lost_rays", "exact_retrace"] + [f"worst_pv_{r}" for r in REFERENCES])


def trial_rows(trials: dict, F: int, n: int) -> list[list]:
    rows = []
    for t in sorted(tr for tr in trials if tr < n):
        r = trials[t]
        pv = r["pv"]
        worst = float(np.max(pv)) if np.all(np.isfinite(pv)) else math.nan
        rows.append([t, worst, *[float(v) for v in pv], float(r["sag_rms_um"]), float(r["slope_urad"]),
                     int(r["lost"]), int(r["exact"]), *[float(r["worst_by"][name]) for name in REFERENCES]])
    return rows


def read_trials(path: Path, F: int) -> dict:
    """Trials of a CSV written by this module: {trial: {pv, sag_rms_um, slope_urad, lost, exact, worst_by}}."""
    out = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return out
    if not lines or lines[0].split(",") != trial_header(F):
        return out
    for line in lines[1:]:
        try:
            r = read_trials_line(line.split(","), F)
        except ValueError:
            continue
        if r is not None:
            out[r[0]] = r[1]
    return out


def resumable(data_path: Path | None, state_path: Path | None, chash: str) -> bool:
    """Whether an earlier run left ``data_path`` with a state file recording the same inputs."""
    import yaml

    if data_path is None or state_path is None or not data_path.is_file() or not state_path.is_file():
        return False
    try:
        st = yaml.safe_load(state_path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(st, dict) and st.get("config_hash") == chash


def read_trials_line(parts: list[str], F: int):
    """(trial, record) from the fields of a trial CSV row (without any leading column)."""
    nr = len(REFERENCES)
    if len(parts) != F + 6 + nr:
        return None
    t = int(parts[0])
    pv = np.array([float(v) for v in parts[2:2 + F]])
    return t, {"pv": pv, "sag_rms_um": float(parts[2 + F]), "slope_urad": float(parts[3 + F]),
               "lost": int(parts[4 + F]), "exact": bool(int(parts[5 + F])),
               "worst_by": {name: float(v) for name, v in zip(REFERENCES, parts[6 + F:])}}


def stack_trials(tr: dict, n: int) -> dict:
    return {"pv": np.stack([tr[t]["pv"] for t in range(n)]), "sag": np.array([tr[t]["sag_rms_um"] for t in range(n)]),
            "slope": np.array([tr[t]["slope_urad"] for t in range(n)]), "lost": np.array([tr[t]["lost"] for t in range(n)]),
            "exact": np.array([tr[t]["exact"] for t in range(n)]),
            "worst_by": {name: np.array([tr[t]["worst_by"][name] for t in range(n)]) for name in REFERENCES}}


def unstack_trials(e: dict, n: int) -> dict:
    """The inverse of :func:`stack_trials` (per-trial records for the CSV writers)."""
    return {t: {"pv": e["pv"][t], "sag_rms_um": e["sag"][t], "slope_urad": e["slope"][t], "lost": e["lost"][t],
                "exact": bool(e["exact"][t]), "worst_by": {name: e["worst_by"][name][t] for name in REFERENCES}}
            for t in range(n)}


def previous_doc(path: Path, system_sha256: str, k: int) -> dict:
    """An existing montecarlo.yaml of the same system and surface, else {}."""
    import yaml

    if not path.is_file():
        return {}
    try:
        d = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return {}
    if not isinstance(d, dict) or d.get("kind") != "monte-carlo" or d.get("system_sha256") != system_sha256 \
            or d.get("surface") != k:
        return {}
    d["bands"] = [bd for bd in d.get("bands", []) if isinstance(bd, dict) and "key" in bd]
    return d


# the band sampler's trial CSV: every drawn trial, whether it was accepted, its PV on the
# class's reference per field and the scale drawn

def band_trial_header(F: int) -> list[str]:
    return (["trial", "accepted", "worst_pv_waves"] + [f"pv_f{i}" for i in range(F)]
            + ["drawn_scale", "sag_rms_um", "slope_urad", "lost_rays", "exact_retrace"]
            + [f"worst_pv_{r}" for r in REFERENCES])


def band_trial_rows(trials: dict, F: int, n: int) -> list[list]:
    rows = []
    for t in sorted(tr for tr in trials if tr < n):
        r = trials[t]
        pv = r["pv"]
        worst = float(np.max(pv)) if np.all(np.isfinite(pv)) else math.nan
        rows.append([t, int(r["accepted"]), worst, *[float(v) for v in pv], float(r["scale"]),
                     float(r["sag_rms_um"]), float(r["slope_urad"]), int(r["lost"]), int(r["exact"]),
                     *[float(r["worst_by"][name]) for name in REFERENCES]])
    return rows


def read_band_trials(path: Path, F: int) -> dict:
    """Trials of a band-sampler CSV written by :func:`band_trial_rows` (resume)."""
    out = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return out
    if not lines or lines[0].split(",") != band_trial_header(F):
        return out
    nr = len(REFERENCES)
    for line in lines[1:]:
        parts = line.split(",")
        if len(parts) != F + 8 + nr:
            continue
        try:
            out[int(parts[0])] = {
                "accepted": bool(int(parts[1])), "pv": np.array([float(v) for v in parts[3:3 + F]]),
                "scale": float(parts[3 + F]), "sag_rms_um": float(parts[4 + F]), "slope_urad": float(parts[5 + F]),
                "lost": int(parts[6 + F]), "exact": bool(int(parts[7 + F])),
                "worst_by": {name: float(v) for name, v in zip(REFERENCES, parts[8 + F:])}}
        except ValueError:
            continue
    return out


class TrialFile:
    """One band's trial CSV and its state file (both experiments, envelope and band sampler):
    the trials a resumed run already has (``done``, trial -> row dict, when the state's config
    hash matches), the blocks still to compute, the atomic save after the run or on Ctrl-C."""

    def __init__(self, run: Path | None, key: str, chash: str, config: dict, resume: bool, reader, header: list,
                 rows, F: int, trials: int):
        from ..rundir import RunDir
        from .constants import BLOCK

        rd = RunDir(run) if run is not None else None
        self.csv_path = rd.trials_csv(key) if rd is not None else None
        self.state_path = rd.trials_state(key) if rd is not None else None
        self.chash, self.config, self.rows, self.header, self.F, self.trials = chash, config, rows, header, F, trials
        self.done: dict = {}
        if resume and resumable(self.csv_path, self.state_path, chash):
            self.done = reader(self.csv_path, F)
        self.todo = [bl for bl in range(-(-trials // BLOCK))
                     if any(t not in self.done for t in range(bl * BLOCK, min((bl + 1) * BLOCK, trials)))]

    def finished(self) -> int:
        return sum(1 for t in self.done if t < self.trials)

    def save(self, complete: bool) -> None:
        import yaml

        from ...native import atomic_write_text

        if self.csv_path is None:
            return
        atomic_write_text(self.csv_path, csv_text(self.header, self.rows(self.done, self.F,
                                                                         self.trials if complete else 1 << 62)))
        atomic_write_text(self.state_path, yaml.safe_dump({"config_hash": self.chash, "config": self.config,
                                                           "trials_written": len(self.done), "complete": complete},
                                                          sort_keys=False))

    def run(self, runner, spec: dict, payload: dict, on_result, label: str) -> None:
        """``runner.run`` over the blocks to do, then save; on Ctrl-C save what is finished and
        raise MonteCarloInterrupted."""
        from .constants import MonteCarloInterrupted

        try:
            runner.run(spec, self.todo, payload, on_result)
        except KeyboardInterrupt:
            self.save(False)
            raise MonteCarloInterrupted(f"{label}: {self.finished()} of {self.trials} trials finished and written; "
                                        "continue with --resume") from None
        self.save(True)

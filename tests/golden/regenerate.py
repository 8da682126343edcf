"""Regenerate the regression pins in tests/golden/montecarlo_oap/ (NOT a truth; see README.md).

The pins freeze what one small ``analyze`` + ``montecarlo`` run writes today, so that a refactor
of the Monte Carlo (code moved, not changed) can be checked to leave every output bit for bit
the same. They say nothing about whether the numbers are right: the tests that compare against
independent truths live in tests/test_montecarlo.py and tests/test_analysis.py.

    python tests/golden/regenerate.py            # rewrite the pins from the current code
    python tests/golden/regenerate.py --check    # compare only (what tests/test_golden.py does)
    python tests/golden/regenerate.py --out DIR  # also keep the run directory in DIR

Regenerate only from code whose outputs are meant to change (and say why in the commit); a
refactor must pass ``--check`` unchanged.

The run: the off-axis mirror of tests/_systems.py (3 fields near its axis, as in
tests/test_montecarlo.py), surface M1, W_exp 1 λ, bands
0:2 and 0:inf µrad, 15 Zernike terms, pupil polar:8x4, forward check on; then the envelope
Monte Carlo (200 trials, seed 3, one process) and the traditional σ_90 (24 trials per σ), run
through the public facade :func:`surfvar.montecarlo` without figures. Every computation runs with
one BLAS thread (OpenBLAS rounds a product differently for different thread counts).

Also pinned (``paths.csv``): the Monte Carlo's exact trace path and its fallback from the fast
path, which that run does not reach (:func:`_trace_paths`).

What is compared: every file of the run directory except figures; YAML files with the entries
that record when or how fast (timestamps, seconds, trials per second), the package version and
plugin distribution removed; CSV files verbatim. The system file is recorded by its name
relative to the run directory's parent, so no path of this machine enters the pins.

Two comparisons (tests/test_golden.py runs both where it can):

* :func:`compare_within_tolerance`, on any machine: every pinned value must be there and equal
  its pin within the tolerance :data:`TOLERANCES` states for its quantity (found from its YAML key
  or CSV column); integers, strings, booleans, counts and the shares made of counts exactly.
  Entries an output gained since the pins were made are allowed (and listed); a missing entry, a
  list of another length or a value out of tolerance is a difference. Files larger than
  :data:`MAX_COPY` are compared on the sample the pins keep (every ``stride``-th CSV row; band YAML
  files without the map text they embed, which ``maps/`` holds).
* :func:`compare`, where the numerical stack is the one the pins were made on (their
  ``fingerprint``): every file identical to its pin, bit for bit (SHA-256 of the normalized text).
"""
from __future__ import annotations

import argparse
import difflib
import hashlib
import json
import math
import platform
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PINS = HERE / "montecarlo_oap"
MANIFEST = PINS / "manifest.json"
#: files larger than this are pinned by their SHA-256 and a sample (the 101×101 variation maps and
#: the band files that embed them): CSV files every ``stride``-th row, YAML files without the
#: long embedded texts of :data:`SAMPLE_DROP`
MAX_COPY = 200_000
SAMPLE_BYTES = 120_000
SAMPLE_DROP = ("_map_csv",)

#: (name pattern, relative, absolute tolerance, what): the first pattern found in a value's YAML key
#: (or CSV column) decides; a relative and an absolute tolerance both allow (|a - b| <= abs + rel |a|).
#: Shares made of counts (yields, rates, their Wilson intervals) are exact: they change only when a
#: trial crosses W, which last-bit differences do not make it do unless it lies within ~1e-9 λ of W.
TOLERANCES = (
    ("coefficient", 1e-7, 1e-12, "basis coefficients (mm): a solve amplifies last bits by ~1e5"),
    ("sigma_90", 1e-9, 1e-9, "the traditional σ90 and its interval (µm)"),
    ("yield", 0.0, 0.0, "yields and their Wilson intervals: shares of counts, exact"),
    ("rate", 0.0, 0.0, "acceptance and escape rates: shares of counts, exact"),
    ("share", 0.0, 0.0, "pass shares: shares of counts, exact"),
    ("_um", 1e-9, 1e-9, "sag, width and RMS values (µm)"),
    ("_waves", 1e-9, 1e-9, "wavefront PV and RMS (waves)"),
    ("pv", 1e-9, 1e-9, "per-field PV columns (waves)"),
    ("_urad", 1e-9, 1e-6, "slopes (µrad)"),
    ("_mm", 1e-9, 1e-9, "lengths and OPLs (mm)"),
    ("_rad", 1e-9, 1e-15, "slopes and angles (rad)"),
    ("f1", 1e-6, 1e-15, "residuals f1, C1, C2 of the solves"),
    ("", 1e-9, 1e-12, "any other number"),
)
#: per file, a tolerance that replaces TOLERANCES for every number in it
FILE_TOLERANCES = {
    "paths.csv": (1e-6, 1e-9, "trace paths at 1000 times the band's error: rays that graze surfaces and turn "
                              "by tens of degrees carry last-bit differences to ~2e-7 of an OPL"),
}
#: entries not compared within tolerance, with the reason (compared exactly on the pins' own stack)
NOT_COMPARED = {
    "config_hash": "a digest of the run's settings and its band surfaces' coefficients (compared within tolerance)",
    "surfaces": "a digest of the band surfaces' coefficients (compared within tolerance)",
    "linv": "a digest of a whitening matrix",
    "slope_band_widened": "whether the stress sampler widened the slope band by the ~1e-12 µrad its band surfaces "
                          "overshoot it: a decision on a number at its bound (the band used is compared within "
                          "tolerance)",
}

ANALYSIS = dict(surface="M1", threshold=1.0, bands=["0:2", "0:inf"], fields="system", pupil="polar:8x4", terms=15,
                forward_check=True)
MONTECARLO = dict(trials=200, seed=3, jobs=1, traditional=True, traditional_trials=24, figures=False)

# entries that record when, how fast, with which version or from where (dropped before comparing)
_DROP = {"created", "computed", "seconds", "trials_per_second", "surfvar_version", "surfvar", "version",
         "distribution"}


def _systems():
    sys.path.insert(0, str(HERE.parent))
    from _systems import off_axis_mirror

    return off_axis_mirror(((0.0, 0.0), (0.0, 0.03), (0.02, -0.03)), name="golden-oap")


def fingerprint() -> dict:
    """What the last bits depend on besides the code: the numerical stack and the CPU."""
    import numpy as np
    import scipy

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as feats
    cfg = {}
    try:
        cfg = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        cfg = {k: cfg.get(k) for k in ("name", "version")}
    except Exception:  # pragma: no cover - informational
        pass
    return {"python": platform.python_version(), "machine": platform.machine(), "numpy": np.__version__,
            "scipy": scipy.__version__, "blas": cfg, "cpu_features": sorted(k for k, v in feats.items() if v)}


def build(root: Path) -> Path:
    """Write the system, run the analysis and the Monte Carlo under ``root``; returns the run directory."""
    import surfvar
    from surfvar import native
    from surfvar.analysis.tolerance import analyze

    try:
        from surfvar.analysis.montecarlo import OneBlasThread as one_blas_thread
    except ImportError:      # before the Monte Carlo became a package
        from surfvar.analysis.montecarlo import _OneBlasThread as one_blas_thread

    system = _systems()
    src = root / "oap.yaml"
    native.save(system, src)
    run = root / "run"
    a = dict(ANALYSIS)
    import inspect

    if "envelope" in inspect.signature(analyze).parameters:
        a["envelope"] = "paper"          # the pins are of the paper's envelope (the default since then is guaranteed)
    with one_blas_thread():
        analyze(system, a.pop("surface"), a.pop("threshold"), a.pop("bands"), run_dir=run, source=src.name, **a)
        surfvar.montecarlo(run, **MONTECARLO)
        _trace_paths(run, root / "paths.csv")
    return run


def _trace_paths(run: Path, out: Path) -> None:
    """The Monte Carlo's two trace paths on trials the run above does not reach: the exact path
    (Newton with the batched overlay) on one block of band 0:inf, and the fast path at 1000 times
    that error, where some trials fail the spot check and are re-traced exactly. Written to ``out``:
    per trial and path the OPL of every ray to the fixed spheres and the PV per field under
    every reference (repr floats)."""
    import numpy as np
    import yaml

    from surfvar.analysis import montecarlo as mc
    from surfvar.analysis.bands import Band

    summary, system = mc.load_run(run)
    inp = summary["inputs"]
    ctx = mc.build_context(system, inp["surface"], inp["fields"], inp["pupil"], inp["wavelength_um"])
    band = Band(0.0, float("inf"), "slope")
    es = yaml.safe_load((run / "bands" / f"{band.key}.yaml").read_text(encoding="utf-8"))["error_surface"]
    model = mc.envelope_model(ctx, es["upper"], es["lower"], band)
    A = mc.sample_envelope(model, 11, 7, 0)
    lines = ["path,trial,exact_retrace,lost,pv_fixed...,pv_centroid...,pv_chief...,T_fixed..."]
    for name, rows, method in (("exact", A, "exact"), ("local_x1000", A * 1000.0, "local")):
        tr = mc.trace_trials(ctx, model, rows, method=method)
        for i in range(rows.shape[0]):
            vals = [*(tr.pv[r][i] for r in ("fixed", "centroid", "chief"))]
            nums = np.concatenate([*vals, tr.T_fixed[i]])
            lines.append(",".join([name, str(i), str(int(tr.exact[i])), str(int(tr.lost[i]))]
                                  + [repr(float(v)) for v in nums]))
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _clean(d):
    if isinstance(d, dict):
        return {k: _clean(v) for k, v in d.items() if k not in _DROP}
    if isinstance(d, list):
        return [_clean(v) for v in d]
    return d


def collect(run: Path) -> dict[str, str]:
    """``{relative path: normalized text}`` of every pinned file of a run directory."""
    import yaml

    out = {}
    for p in sorted(run.rglob("*")):
        rel = p.relative_to(run).as_posix()
        if not p.is_file() or rel.startswith("figures/") or rel.endswith(".html"):
            continue
        text = p.read_text(encoding="utf-8")
        if p.suffix == ".yaml":
            text = yaml.safe_dump(_clean(yaml.safe_load(text)), sort_keys=False)
        out[rel] = text
    return out


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def sample(rel: str, text: str, stride: int | None = None) -> tuple[str, dict]:
    """The part of a large pinned file that is kept as text: a CSV's header and every
    ``stride``-th row (chosen so the sample stays near :data:`SAMPLE_BYTES`), a YAML file without
    the entries of :data:`SAMPLE_DROP`. Returns (text, manifest entries that say how)."""
    if rel.endswith(".csv"):
        lines = text.splitlines()
        if stride is None:
            stride = max(1, -(-len(text.encode("utf-8")) // SAMPLE_BYTES))
        return "\n".join([lines[0]] + lines[1::stride]) + "\n", {"stride": stride}
    import yaml

    d = yaml.safe_load(text)
    if isinstance(d, dict):
        d = {k: v for k, v in d.items() if k not in SAMPLE_DROP}
    return yaml.safe_dump(d, sort_keys=False), {"dropped": list(SAMPLE_DROP)}


def write(files: dict[str, str]) -> None:
    for old in PINS.rglob("*"):
        if old.is_file() and old.name not in ("README.md",):
            old.unlink()
    manifest = {"fingerprint": fingerprint(), "analysis": ANALYSIS, "montecarlo": MONTECARLO,
                "tolerances": [list(t) for t in TOLERANCES], "files": {}}
    for rel, text in files.items():
        entry = {"sha256": _digest(text), "bytes": len(text.encode("utf-8"))}
        if entry["bytes"] <= MAX_COPY:
            dst = PINS / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_text(text, encoding="utf-8")
            entry["copy"] = rel
        else:
            small, how = sample(rel, text)
            dst = PINS / (rel + ".sample")
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_text(small, encoding="utf-8")
            entry.update(sample=rel + ".sample", **how)
        manifest["files"][rel] = entry
    MANIFEST.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")


def tolerance(name: str) -> tuple[float, float]:
    """(relative, absolute) tolerance of a value named ``name`` (:data:`TOLERANCES`)."""
    low = str(name).lower()
    for pat, rel, ab, _ in TOLERANCES:
        if pat in low:
            return rel, ab
    return TOLERANCES[-1][1], TOLERANCES[-1][2]


def _number(v):
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, (int, float)):
        return v
    try:
        return int(v) if str(v).strip().lstrip("+-").isdigit() else float(v)
    except (TypeError, ValueError):
        return None


def _close(a, b, name: str, exact: bool, tol: tuple | None = None) -> bool:
    x, y = _number(a), _number(b)
    if x is None or y is None:
        return str(a) == str(b) if not (isinstance(a, bool) or isinstance(b, bool)) else a == b
    if isinstance(x, int) and isinstance(y, int):
        return x == y
    x, y = float(x), float(y)
    if math.isnan(x) or math.isnan(y):
        return math.isnan(x) and math.isnan(y)
    if math.isinf(x) or math.isinf(y):
        return x == y
    rel, ab = (0.0, 0.0) if exact else (tol or tolerance(name))
    return abs(x - y) <= ab + rel * abs(x)


def _walk(where: str, name: str, pin, now, exact: bool, problems: list, added: list) -> None:
    if not exact and name in NOT_COMPARED:
        return
    if isinstance(pin, str) and isinstance(now, str) and name.startswith("_") and name.endswith("_csv") \
            and pin != now:
        problems += _compare_text(where + ".csv", pin, now, exact, added)     # a CSV the YAML embeds
        return
    if isinstance(pin, dict):
        if not isinstance(now, dict):
            problems.append(f"{where}: a mapping in the pin, {type(now).__name__} now")
            return
        for k, v in pin.items():
            if k not in now:
                problems.append(f"{where}.{k}: pinned but no longer written")
            else:
                _walk(f"{where}.{k}", str(k), v, now[k], exact, problems, added)
        added += [f"{where}.{k}" for k in now if k not in pin]
    elif isinstance(pin, list):
        if not isinstance(now, list) or len(now) != len(pin):
            problems.append(f"{where}: {len(pin)} pinned items, "
                            f"{len(now) if isinstance(now, list) else type(now).__name__} now")
            return
        for i, (a, b) in enumerate(zip(pin, now)):
            _walk(f"{where}[{i}]", name, a, b, exact, problems, added)
    elif not _close(pin, now, name, exact):
        rel, ab = (0.0, 0.0) if exact else tolerance(name)
        problems.append(f"{where}: pinned {pin!r}, now {now!r} (tolerance rel {rel:g}, abs {ab:g})")


def _csv_rows(text: str):
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[0].split(","), [ln.split(",") for ln in lines[1:]]


def _compare_text(rel: str, pin: str, now: str, exact: bool, added: list) -> list[str]:
    problems: list[str] = []
    if rel.endswith((".yaml", ".sample")) and not rel.endswith(".csv.sample"):
        import yaml

        _walk(rel, "", yaml.safe_load(pin), yaml.safe_load(now), exact, problems, added)
        return problems
    head_p, rows_p = _csv_rows(pin)
    head_n, rows_n = _csv_rows(now)
    if head_p != head_n:
        return [f"{rel}: columns {head_p[:8]}... pinned, {head_n[:8]}... now"]
    if len(rows_p) != len(rows_n):
        return [f"{rel}: {len(rows_p)} rows pinned, {len(rows_n)} now"]
    ft = FILE_TOLERANCES.get(rel)
    for i, (a, b) in enumerate(zip(rows_p, rows_n)):
        if len(a) != len(b):
            problems.append(f"{rel}: row {i + 1}: {len(a)} cells pinned, {len(b)} now")
            continue
        for j, (x, y) in enumerate(zip(a, b)):
            col = head_p[j] if len(head_p) == len(a) else (head_p[j] if j < len(head_p) - 1 else "")
            if not _close(x, y, col, exact, ft[:2] if ft else None):
                rel_t, ab = (0.0, 0.0) if exact else (ft[:2] if ft else tolerance(col))
                problems.append(f"{rel}: row {i + 1}, column {col or j + 1}: pinned {x}, now {y} (tolerance rel "
                                f"{rel_t:g}, abs {ab:g})")
                if len(problems) > 20:
                    return problems + ["..."]
    return problems


def compare_within_tolerance(files: dict[str, str], exact: bool = False) -> tuple[list[str], list[str]]:
    """(differences, entries added since the pins) between ``files`` and the pins, value by value
    within :data:`TOLERANCES` (``exact``: no tolerance at all)."""
    manifest = json.loads(MANIFEST.read_text(encoding="utf-8"))
    pinned = manifest["files"]
    problems: list[str] = []
    added: list[str] = []
    for rel in sorted(set(pinned) - set(files)):
        problems.append(f"{rel}: pinned but not written by the run")
    for rel in sorted(set(files) & set(pinned)):
        entry = pinned[rel]
        text = files[rel]
        if "copy" in entry:
            problems += _compare_text(rel, (PINS / entry["copy"]).read_text(encoding="utf-8"), text, exact, added)
        elif "sample" in entry:
            small, _ = sample(rel, text, entry.get("stride"))
            problems += _compare_text(entry["sample"], (PINS / entry["sample"]).read_text(encoding="utf-8"), small,
                                      exact, added)
        else:
            problems.append(f"{rel}: pinned by its hash only (no text to compare within tolerance)")
    added += [f"{rel}: a new file" for rel in sorted(set(files) - set(pinned))]
    return problems, added


def compare(files: dict[str, str]) -> list[str]:
    """Differences between ``files`` and the pins (empty: identical)."""
    manifest = json.loads(MANIFEST.read_text(encoding="utf-8"))
    pinned = manifest["files"]
    problems = []
    for rel in sorted(set(pinned) - set(files)):
        problems.append(f"{rel}: pinned but not written by the run")
    for rel in sorted(set(files) - set(pinned)):
        problems.append(f"{rel}: written by the run but not pinned")
    for rel in sorted(set(files) & set(pinned)):
        text = files[rel]
        if _digest(text) == pinned[rel]["sha256"]:
            continue
        msg = f"{rel}: differs from the pin"
        if "copy" in pinned[rel]:
            old = (PINS / pinned[rel]["copy"]).read_text(encoding="utf-8").splitlines()
            diff = list(difflib.unified_diff(old, text.splitlines(), "pinned", "now", n=0, lineterm=""))
            msg += "\n" + "\n".join(diff[:40]) + ("\n..." if len(diff) > 40 else "")
        problems.append(msg)
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the pins instead of rewriting them")
    ap.add_argument("--out", type=Path, help="keep the run directory here (default: a temporary one)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        run = build(root)
        files = collect(run)
        files["paths.csv"] = (root / "paths.csv").read_text(encoding="utf-8")
    if args.check:
        problems = compare(files)
        print("\n".join(problems) if problems else f"identical to the pins ({len(files)} files)")
        tol, added = compare_within_tolerance(files)
        print("\n".join(tol) if tol else f"within the stated tolerances ({len(files)} files; "
                                           f"{len(added)} entries added since the pins)")
        return 1 if (problems or tol) else 0
    write(files)
    print(f"wrote {len(files)} pinned files to {PINS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

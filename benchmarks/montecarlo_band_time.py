"""The band sampler's Monte Carlo of a guaranteed run: 2000 trials on the independent denser ray
set, wall and CPU, beside the previous implementation (the baseline) in the same run.

The case (issue 20): ``surfvar analyze two-mirror --surface M2 --threshold 0.6 --band 1:1.5
--band 6:8 -o RUN`` (made here unless ``--run`` names one; ~3–4 min), then
``montecarlo(RUN, bands=[BAND], trials=2000)`` with the band sampler's default ray set (fields
``grid:6x8`` × pupil ``polar:51x51``: 48 × 2602 rays, independent of the analysis's 35 × 2026).

Timed, each run in its own process from a fresh copy of the run directory (so nothing resumes),
the configurations interleaved so that machine load hits them alike, medians of ``--repeat``:

* ``fast``: this checkout, jobs 1 and 2, BLAS pinned to one thread (what the Monte Carlo does) and
  at the library's default (``SURFVAR_MC_BLAS=default``, on ``--blas-default-trials`` trials: it is
  several times slower), quiet and under load (``--hogs`` busy processes,
  ``python -c "while True: pass"``, started for the loaded rows);
* ``baseline``: the code of ``--baseline-rev`` (exported with ``git archive``), pinned, jobs 1 and 2,
  quiet and loaded, on ``--baseline-trials`` trials (its time per trial is ~10× longer); its
  columns scaled to the fast rows' trial count are marked "(scaled)";
* optionally (``--dask``) a Dask LocalCluster of 2 workers, and (``--cli``) the whole command
  ``surfvar montecarlo RUN --trials N`` (both bands, figures and report).

Wall: the whole call (loading the run, the nominal trace, the basis at the nominal hits in every
worker, the trials, writing the files). CPU: user + system of the process and every worker
(``getrusage`` of the waited-for children). "trials s": the trials alone (``trace.seconds``).
The last table checks the answers: the fast runs' trial CSVs against each other (bit for bit) and
against the baseline's trials (acceptance, pass/fail and worst-field PV per trial).

    python benchmarks/montecarlo_band_time.py                       # ~1 h on the 2-core machine
    python benchmarks/montecarlo_band_time.py --run RUN --repeat 1 --trials 500 --baseline-trials 64
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average, machine_summary, print_table  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

DRIVER = r"""
import hashlib, json, os, sys, time
t0 = time.perf_counter()
src = os.environ.get("SURFVAR_BENCH_SRC")
if src:      # the baseline's source first, ahead of an editable install's import hook
    sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in getattr(f, "__module__", "")]
    sys.path.insert(0, src)
import surfvar
from surfvar.analysis import montecarlo as mc
run, band, trials, jobs, sched = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
res = mc.montecarlo(run, bands=[band], trials=trials, seed=0, jobs=jobs, scheduler=(sched or None))
wall = time.perf_counter() - t0
bd = res.summary["bands"][0]
from surfvar.analysis.rundir import RunDir
text = RunDir(run).trials_csv(bd["key"]).read_text(encoding="utf-8")
print("RESULT " + json.dumps({"wall": wall, "trials_s": bd["trace"]["seconds"], "accepted": bd["accepted_trials"],
      "escaped": bd["escaped_trials"], "lps": bd["trace"].get("exact_tilt_lps"), "executor": res.summary["settings"]["executor"],
      "sha": hashlib.sha256(text.encode()).hexdigest(), "csv": text, "surfvar": surfvar.__file__}))
"""


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _measure(cmd: list, env: dict) -> tuple[float, float, str]:
    c0, t0 = _children_cpu(), time.perf_counter()
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if out.returncode != 0:
        raise SystemExit(f"failed: {' '.join(cmd)}\n{out.stderr[-3000:]}")
    return wall, cpu, out.stdout


def _csv_rows(text: str) -> dict:
    lines = text.splitlines()
    head = lines[0].split(",")
    return {int(ln.split(",")[0]): dict(zip(head, (float(v) for v in ln.split(",")))) for ln in lines[1:]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=None, help="an existing run directory of the case (else made here)")
    ap.add_argument("--band", default="6:8")
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--baseline-rev", default="02f35c4", help="git revision of the baseline (none: skip)")
    ap.add_argument("--baseline-trials", type=int, default=160)
    ap.add_argument("--hogs", type=int, default=1, help="busy processes for the loaded rows (0: no loaded rows)")
    ap.add_argument("--no-blas-default", action="store_true", help="skip the BLAS-default rows")
    ap.add_argument("--blas-default-trials", type=int, default=160,
                    help="trials of the BLAS-default rows (OpenBLAS's thread pool makes them several times slower)")
    ap.add_argument("--dask", action="store_true", help="also a Dask LocalCluster of max(--jobs) workers (quiet)")
    ap.add_argument("--cli", action="store_true", help="also the whole `surfvar montecarlo RUN --trials N` (quiet, jobs max)")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="surfvar-mcband-bench-"))
    hogs: list = []
    try:
        print(machine_summary() + (f"; load average {load_average():.2f}" if load_average() is not None else ""))
        run = args.run
        if run is None:
            run = tmp / "run"
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "surfvar.cli", "analyze", "two-mirror", "--surface", "M2",
                            "--threshold", "0.6", "--band", "1:1.5", "--band", "6:8", "-o", str(run), "--no-figures"],
                           check=True, capture_output=True)
            print(f"fixture: surfvar analyze two-mirror M2, W 0.6, bands 1:1.5 and 6:8 in {time.perf_counter() - t0:.0f} s")
        base_src = None
        if args.baseline_rev.lower() != "none":
            base_src = tmp / "baseline"
            base_src.mkdir()
            # the package as pyproject.toml's package-dir assembles it: surfvar/ with importers/,
            # plugins/ and sample_systems/ inside
            parts = {"surfvar": "surfvar", "importers": "surfvar/importers", "plugins": "surfvar/plugins",
                     "sample_systems": "surfvar/sample_systems"}
            arch = subprocess.run(["git", "-C", str(REPO), "archive", args.baseline_rev, *parts], capture_output=True)
            if arch.returncode != 0:
                print(f"baseline {args.baseline_rev}: git archive failed ({arch.stderr.decode()[-200:]}); no baseline")
                base_src = None
            else:
                stage = tmp / "stage"
                stage.mkdir()
                subprocess.run(["tar", "-x", "-C", str(stage)], input=arch.stdout, check=True)
                for src_dir, dst in parts.items():
                    shutil.move(str(stage / src_dir), str(base_src / dst))
        configs = []          # (name, path, jobs, blas, sched, trials, loaded)
        loads = [False] + ([True] if args.hogs > 0 else [])
        for loaded in loads:
            for j in args.jobs:
                configs.append(("fast", j, "pinned", "", args.trials, loaded))
                if not args.no_blas_default:
                    configs.append(("fast", j, "default", "", args.blas_default_trials, loaded))
                if base_src is not None:
                    configs.append(("baseline", j, "pinned", "", args.baseline_trials, loaded))
        if args.dask:
            configs.append(("fast", max(args.jobs), "pinned", "local", args.trials, False))
        results: dict = {c: [] for c in configs}
        cli_runs: list = []
        for rep in range(max(1, args.repeat)):
            for loaded in loads:
                if loaded:
                    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
                    time.sleep(1.0)
                for c in [c for c in configs if c[5] == loaded]:
                    name, j, blas, sched, n, _ = c
                    d = tmp / f"r{rep}"
                    shutil.rmtree(d, ignore_errors=True)
                    shutil.copytree(run, d, ignore=shutil.ignore_patterns("montecarlo", "montecarlo.yaml"))
                    env = dict(os.environ)
                    env.pop("SURFVAR_MC_BLAS", None)
                    if blas == "default":
                        env["SURFVAR_MC_BLAS"] = "default"
                    env.pop("SURFVAR_BENCH_SRC", None)
                    if name == "baseline":
                        env["SURFVAR_BENCH_SRC"] = str(base_src)
                    la = load_average()
                    wall, cpu, out = _measure([sys.executable, "-c", DRIVER, str(d), args.band, str(n), str(j), sched], env)
                    r = json.loads(next(ln for ln in out.splitlines() if ln.startswith("RESULT "))[7:])
                    want = base_src if name == "baseline" else REPO
                    if not Path(r["surfvar"]).resolve().is_relative_to(Path(want).resolve()):
                        raise SystemExit(f"{name}: imported surfvar from {r['surfvar']}, not from {want}")
                    r.update(cpu=cpu, load=la, wall_outer=wall)
                    results[c].append(r)
                    print(f"  run {rep + 1}: {name} jobs={j} BLAS {blas}{' dask' if sched else ''}"
                          f"{' loaded' if loaded else ''}: {n} trials, wall {r['wall']:.1f} s, CPU {cpu:.1f} s, "
                          f"trials {r['trials_s']:.1f} s, load {la:.1f}", flush=True)
                if loaded:
                    for h in hogs:
                        h.kill()
                        h.wait()
                    hogs = []
            if args.cli:
                d = tmp / "cli"
                shutil.rmtree(d, ignore_errors=True)
                shutil.copytree(run, d, ignore=shutil.ignore_patterns("montecarlo", "montecarlo.yaml"))
                la = load_average()
                wall, cpu, _ = _measure([sys.executable, "-m", "surfvar.cli", "montecarlo", str(d), "--trials",
                                         str(args.trials), "--jobs", str(max(args.jobs))], dict(os.environ))
                cli_runs.append((wall, cpu, la))
                print(f"  run {rep + 1}: CLI both bands, figures: wall {wall:.1f} s, CPU {cpu:.1f} s, load {la:.1f}",
                      flush=True)
        med = statistics.median
        rows = []
        for c, rs in results.items():
            if not rs:
                continue
            name, j, blas, sched, n, loaded = c
            scale = args.trials / n
            wall, cpu, tr = med([r["wall"] for r in rs]), med([r["cpu"] for r in rs]), med([r["trials_s"] for r in rs])
            tag = " (scaled)" if scale != 1 else ""
            rows.append([name, ("dask " if sched else "") + str(j), blas, "loaded" if loaded else "quiet", str(n),
                         f"{wall:.1f}", f"{cpu:.1f}", f"{tr:.1f}", f"{1e3 * cpu / n:.1f}",
                         f"{wall + tr * (scale - 1):.0f}{tag}" if scale != 1 else f"{wall:.1f}",
                         f"{med([r['lps'] or 0 for r in rs]) / n:.1f}",
                         f"{med([r['load'] for r in rs if r['load'] is not None] or [float('nan')]):.1f}",
                         " ".join(f"{r['wall']:.0f}" for r in rs)])
        print_table(["path", "jobs", "BLAS", "machine", "trials", "wall s", "CPU s", "trials s", "CPU ms/trial",
                     f"wall for {args.trials}", "exact tilts/trial", "load", "walls"], rows,
                    title=f"\nband sampler, band {args.band}, {args.trials} trials, medians of {max(1, args.repeat)} "
                          f"(rows of fewer trials, scaled: wall for {args.trials} = wall + trials s × (ratio − 1))")
        if cli_runs:
            print(f"\n`surfvar montecarlo RUN --trials {args.trials} --jobs {max(args.jobs)}` (both bands, figures, report): "
                  f"wall {med([w for w, _, _ in cli_runs]):.1f} s, CPU {med([c for _, c, _ in cli_runs]):.1f} s "
                  f"(median of {len(cli_runs)}; load {med([la for _, _, la in cli_runs]):.1f})")
        # agreement
        ref_c = next((c for c in configs if c[0] == "fast" and c[2] == "pinned" and not c[3]), None)
        if ref_c and results[ref_c]:
            ref = results[ref_c][0]
            arows = []
            for c, rs in results.items():
                for r in rs[:1]:
                    name, j, blas, sched, n, loaded = c
                    if name == "fast":
                        la, lb = ref["csv"].splitlines(), r["csv"].splitlines()
                        k = min(len(la), len(lb))
                        diff = sum(1 for x, y in zip(la[:k], lb[:k]) if x != y)
                        same = f"bit for bit ({k - 1} trials)" if diff == 0 else f"{diff} of {k - 1} rows differ"
                        arows.append([name, ("dask " if sched else "") + str(j), blas, "loaded" if loaded else "quiet",
                                      same, "-", "-", "-"])
                    else:
                        a, b = _csv_rows(ref["csv"]), _csv_rows(r["csv"])
                        ts = [t for t in b if t in a]
                        acc = all(a[t]["accepted"] == b[t]["accepted"] for t in ts)
                        wa = [a[t]["worst_pv_waves"] for t in ts]
                        wb = [b[t]["worst_pv_waves"] for t in ts]
                        d = max(abs(x - y) for x, y in zip(wa, wb))
                        pf = all((x <= 0.6) == (y <= 0.6) for x, y in zip(wa, wb))
                        arows.append([name, str(j), blas, "loaded" if loaded else "quiet", f"{len(ts)} trials",
                                      "yes" if acc else "NO", "yes" if pf else "NO", f"{d:.1e}"])
            print_table(["path", "jobs", "BLAS", "machine", "CSV vs fast jobs=1 pinned", "same accept", "same pass/fail",
                         "max |Δ worst PV| λ"], arows, title="\nanswers")
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Seconds per band of the guaranteed envelope beside the paper's envelope (the baseline), on the
paper-sized problem, with BLAS threads as the machine sets them and pinned to one.

``two-mirror`` mirror 2, W_exp = 0.6 λ, 70 Zernike terms, 35 fields (``grid:5x7``) × 45×45 polar
rays, the README's bands. Timed: one band from the error basis to the finished band (maps,
real-ray check); the guaranteed rows exclude the nominal trace (shared, once), the paper rows are
one whole `analyze()` call of the band (its nominal trace, ~1–3 s, included). Runs are interleaved so that machine
load hits every configuration alike; ``--load N`` starts N busy processes for the whole run, to
time the shared-machine case. ``analyze`` and the guaranteed envelope pin BLAS to one thread
themselves (their linear algebra is many small products); the "default" and "1 thread" rows then
agree, and the table before that choice (in benchmarks/README.md) shows why it was made.

    python benchmarks/guarantee_time.py                       # 3 runs per configuration
    python benchmarks/guarantee_time.py --repeat 5 --load 2 --band 1:1.5
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average, machine_summary, print_table, time_interleaved  # noqa: E402


def _spin(stop_at: float) -> None:
    x = 0.0
    while time.time() < stop_at:
        x += 1.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--band", action="append", default=None, help="LO:HI µrad (default: 0:0.5, 1:1.5, 6:8)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--load", type=int, default=0, help="busy processes running beside the benchmark")
    ap.add_argument("--fields", default="grid:5x7")
    ap.add_argument("--pupil", default="polar:45x45")
    ap.add_argument("--analysis-rays", action="store_true", help="guaranteed envelope on the analysis rays only "
                    "(--coverage analysis)")
    args = ap.parse_args()
    bands = args.band or ["0:0.5", "1:1.5", "6:8"]

    import numpy as np
    import surfvar
    from surfvar import registry
    from surfvar.analysis import tolerance
    from surfvar.analysis.bands import parse_band
    from surfvar.analysis.engine import prepare
    from surfvar.analysis.guarantee.envelope import GuaranteeRun
    from surfvar.analysis.montecarlo.blas import OneBlasThread

    system = surfvar.load("two-mirror")
    k = system.resolve_surface("M2")
    setup = prepare(system, k, args.fields, args.pupil)
    t = time.perf_counter()
    with OneBlasThread():
        grun = GuaranteeRun(system, [k], setup.fields, setup.pupil, setup.wavelength_um, registry.get_basis("zernike"),
                            70, [setup.footprint], "piston-tilt", dense=not args.analysis_rays)
    print(f"check rays and spaces (once per analysis, not in the rows): {time.perf_counter() - t:.1f} s, "
          f"{grun.cr.N} check rays over {grun.cr.F} fields", flush=True)
    cls = registry.get_class("slope-rms")
    results: dict = {}

    def guaranteed(band):
        def run(_):
            b = parse_band(band)
            grun.lp = None                      # cold: no LP kept warm from an earlier band
            r = grun.band(grun.bind(cls, b.lo, b.hi), 0.6)
            w = None if r.unbounded else float(r.au[0][0] - r.al[0][0]) * 1e3
            results[("guaranteed", band)] = (w, max((x.pv_waves for x in r.worst), default=float("nan")))
        return run

    def paper(band):
        def run(_):
            r = tolerance.analyze(system, k, 0.6, [band], fields=args.fields, pupil=args.pupil, envelope="paper",
                                  forward_check=False)
            st = r.bands[0]["stats"]
            results[("paper", band)] = (st["variation_rms_um"], st.get("envelope_worst_pv_waves"))
        return run

    jobs, limits = {}, {}
    for band in bands:
        for kind, make in (("paper", paper), ("guaranteed", guaranteed)):
            for blas in ("default", "1 thread"):
                name = f"{band}|{kind}|{blas}"
                jobs[name] = (make(band), None)
                limits[name] = None if blas == "default" else 1

    current = {"ctx": None}

    def before(name):
        if current["ctx"] is not None:
            current["ctx"].__exit__(None, None, None)
        current["ctx"] = OneBlasThread() if limits[name] else None
        if current["ctx"] is not None:
            current["ctx"].__enter__()

    spinners = []
    if args.load:
        stop_at = time.time() + 24 * 3600
        spinners = [mp.Process(target=_spin, args=(stop_at,), daemon=True) for _ in range(args.load)]
        for p in spinners:
            p.start()
    try:
        t = time_interleaved(jobs, args.repeat, before=before)
    finally:
        if current["ctx"] is not None:
            current["ctx"].__exit__(None, None, None)
        for p in spinners:
            p.terminate()
    rows = []
    for band in bands:
        for blas in ("default", "1 thread"):
            tp, tg = t[f"{band}|paper|{blas}"], t[f"{band}|guaranteed|{blas}"]
            wp, pvp = results[("paper", band)]
            wg, pvg = results[("guaranteed", band)]
            rows.append([band, blas, f"{tp.median:.1f}", f"{tg.median:.1f}", f"{tg.median / tp.median:.1f}×",
                         f"{wp:.4f}" if wp is not None else "-", "unbounded" if wg is None else f"{wg:.4f}",
                         f"{pvp:.3f}" if pvp is not None else "-", f"{pvg:.3f}"])
    print(machine_summary())
    print(f"load average at the end: {load_average()}; busy processes beside the run: {args.load}; "
          f"median of {args.repeat} runs")
    print_table(["band", "BLAS", "paper s", "guaranteed s", "ratio", "paper width RMS µm",
                 "guaranteed mean width µm", "paper env. worst PV λ (1st order)", "guaranteed worst PV λ (real)"],
                rows, title="seconds per band: guaranteed envelope beside the paper's (baseline)")


if __name__ == "__main__":
    main()

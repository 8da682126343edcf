"""Regression pin (NOT a truth): a small analysis + Monte Carlo run must write what it wrote when
the pins in tests/golden/ were made (see tests/golden/README.md).

The pins guard refactors of the Monte Carlo and the tracer, whose outputs must not change; the
correctness of those outputs is tested against independent truths elsewhere
(tests/test_montecarlo.py, tests/test_analysis.py).

On any machine the outputs are compared value by value with the tolerances
``regenerate.TOLERANCES`` states per quantity (last bits differ between numerical stacks: BLAS
kernels, SIMD paths). Where the stack is the one the pins were made on, every file must in
addition be identical, bit for bit.
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parent / "golden"


def _regenerate():
    spec = importlib.util.spec_from_file_location("golden_regenerate", GOLDEN / "regenerate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.regression_pin("tests/golden/: outputs of an earlier surfvar run")
def test_analysis_and_montecarlo_outputs_match_the_regression_pins(tmp_path):
    reg = _regenerate()
    manifest = json.loads(reg.MANIFEST.read_text(encoding="utf-8"))
    files = reg.collect(reg.build(tmp_path))
    files["paths.csv"] = (tmp_path / "paths.csv").read_text(encoding="utf-8")
    problems, _added = reg.compare_within_tolerance(files)
    assert not problems, "\n".join(problems)
    # the pins cover what the brief names: every Monte Carlo CSV, the band and run files
    names = set(files)
    assert {"summary.yaml", "sweep.csv", "montecarlo.yaml", "montecarlo/traditional_trials.csv",
            "montecarlo/traditional_evaluations.csv"} <= names
    assert sum(n.startswith("maps/") for n in names) == 2 and sum(n.startswith("forward/") for n in names) == 2
    assert sum(n.endswith("_trials.csv") and n.startswith("montecarlo/slope_") for n in names) == 2
    # on the stack the pins were made on: identical, bit for bit
    if reg.fingerprint() == manifest["fingerprint"]:
        exact = reg.compare(files)
        assert not exact, "\n\n".join(exact)


def test_the_tolerant_comparison_sees_a_change_beyond_its_tolerance():
    """The comparator itself: a pinned value moved by 10× its tolerance is a difference, by a tenth
    of it is not; an entry gone is a difference, an entry added is listed; a count is exact."""
    reg = _regenerate()
    pin = "a:\n  pv_waves: 0.5\n  coefficients_mm: [1.0e-3, 2.0e-3]\n  trials: 200\n  yield_trials: 0.95\n"
    rel, ab = reg.tolerance("pv_waves")
    assert (rel, ab) == (1e-9, 1e-9)
    ok = pin.replace("0.5\n", repr(0.5 + 0.1 * (ab + rel * 0.5)) + "\n")
    far = pin.replace("0.5\n", repr(0.5 + 10 * (ab + rel * 0.5)) + "\n")
    assert reg._compare_text("x.yaml", pin, ok, False, []) == []
    assert len(reg._compare_text("x.yaml", pin, far, False, [])) == 1
    assert len(reg._compare_text("x.yaml", pin, ok, True, [])) == 1            # exact mode: no tolerance
    added: list = []
    assert reg._compare_text("x.yaml", pin, pin + "b: 1\n", False, added) == [] and added == ["x.yaml.b"]
    assert "no longer written" in reg._compare_text("x.yaml", pin, pin.replace("  trials: 200\n", ""), False, [])[0]
    assert reg._compare_text("x.yaml", pin, pin.replace("200", "201"), False, [])
    assert reg._compare_text("x.yaml", pin, pin.replace("0.95", "0.9500000001"), False, [])
    csv = "trial,worst_pv_waves\n0,0.25\n1,0.5\n"
    assert reg._compare_text("t.csv", csv, csv.replace("0.25", "0.2500000000001"), False, []) == []
    assert reg._compare_text("t.csv", csv, csv.replace("0.25", "0.2501"), False, [])

"""Suite-wide conventions: the ``truth`` and ``regression_pin`` markers, and the CI guards.

Markers
-------
``@pytest.mark.truth("KIND: what")``
    The test compares surfvar's numbers with an independent truth. ``KIND`` is one of
    :data:`TRUTH_KINDS`: closed form, OpticStudio export, peer programs (PEER_FIGURES.md, batoid,
    scipy), published data (catalogs, the paper), source file (numbers written in the file an
    importer reads), law (conservation, symmetry, Snell, finite differences), round trip;
    ``what`` names the source. ``tools/count_truth.py`` counts these tests.
``@pytest.mark.regression_pin("why")``
    The expected values were read off surfvar's own output (a sample's design numbers, a
    stored run): the test catches a change, not a wrong answer.

CI guards (active when ``SURFVAR_CI=1``, which ``.ci/run`` sets)
---------------------------------------------------------------
* ``../shared/lenses`` (beside the repository) must exist: without it every comparison with real
  prescription files and OpticStudio exports would skip and the run would still be green.
* The skipped tests must match :data:`ALLOWED_SKIPS` (a reason pattern and how many tests may
  skip for it); more skips than that fail the run.

Outside CI, tests that need ``../shared/lenses`` skip with a message when it is absent, and the
summary says how many did.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"

#: The kinds of independent truth a ``truth`` marker may name (the text before the first ':').
TRUTH_KINDS = ("closed form", "OpticStudio export", "peer programs", "published data", "source file", "law",
               "round trip")

#: (regex on the skip reason, how many tests may skip for it, why that is acceptable in CI)
ALLOWED_SKIPS = [
    (r"pip could not build the example package", 1, "needs network access to build a wheel"),
    (r"no OpenBLAS with thread controls", 1, "depends on the BLAS numpy was built with"),
    (r"optional extra surfvar\[glass\] \(refractiveindex\) not installed", 9,
     "the README's test command does not install the glass extra (tests/test_glass_sources.py, "
     "tests/test_glass_legacy.py)"),
]


def _ci() -> bool:
    return os.environ.get("SURFVAR_CI", "").strip() not in ("", "0")


def pytest_configure(config):
    config.addinivalue_line("markers", "truth(reason): compares with an independent truth; reason = "
                                       "'KIND: source' with KIND one of " + ", ".join(TRUTH_KINDS))
    config.addinivalue_line("markers", "regression_pin(reason): expected values read off surfvar's own output")
    if _ci() and not LENSES.is_dir():
        raise pytest.UsageError(
            f"SURFVAR_CI is set but {LENSES} does not exist: the comparisons with real prescriptions and "
            "OpticStudio exports would all be skipped. Put the shared lenses folder beside the repository "
            "(../shared/lenses).")


def pytest_collection_modifyitems(config, items):
    bad = []
    for item in items:
        for name in ("truth", "regression_pin"):
            for m in item.iter_markers(name):
                reason = m.args[0] if m.args else m.kwargs.get("reason", "")
                if not isinstance(reason, str) or not reason.strip():
                    bad.append(f"{item.nodeid}: @pytest.mark.{name} needs a reason string")
                elif name == "truth" and reason.split(":", 1)[0].strip() not in TRUTH_KINDS:
                    bad.append(f"{item.nodeid}: truth reason {reason!r} must start with one of "
                               + ", ".join(f"'{k}:'" for k in TRUTH_KINDS))
    if bad:
        raise pytest.UsageError("badly marked tests:\n  " + "\n  ".join(bad))


def _skip_reason(report) -> str:
    lr = report.longrepr
    if isinstance(lr, tuple) and len(lr) == 3:
        return str(lr[2])
    return str(lr)


def _skip_excess(skipped) -> list[str]:
    """Skips beyond :data:`ALLOWED_SKIPS`, as messages (empty when within the allowance)."""
    counts = [0] * len(ALLOWED_SKIPS)
    other = []
    for rep in skipped:
        reason = _skip_reason(rep)
        for i, (pattern, _, _) in enumerate(ALLOWED_SKIPS):
            if re.search(pattern, reason):
                counts[i] += 1
                break
        else:
            other.append(f"{rep.nodeid}: {reason}")
    out = [f"{n} skipped for {pat!r}, allowed {limit}" for (pat, limit, _), n in zip(ALLOWED_SKIPS, counts)
           if n > limit]
    if other:
        out.append(f"{len(other)} skipped for reasons not allowed in CI:\n    " + "\n    ".join(other[:20])
                   + ("\n    ..." if len(other) > 20 else ""))
    return out


_SKIPPED: list = []


def pytest_runtest_logreport(report):
    if report.skipped and not hasattr(report, "wasxfail"):
        _SKIPPED.append(report)


def pytest_collectreport(report):
    if report.skipped:
        _SKIPPED.append(report)


def pytest_sessionfinish(session, exitstatus):
    if _ci():
        excess = _skip_excess(_SKIPPED)
        session.config._surfvar_skip_excess = excess
        if excess and session.exitstatus == 0:
            session.exitstatus = 1


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not LENSES.is_dir():
        n = sum(1 for r in _SKIPPED if "shared/lenses" in _skip_reason(r) or str(LENSES) in _skip_reason(r))
        terminalreporter.write_line(f"note: {LENSES} is absent: {n} test(s) comparing with real files and "
                                    "OpticStudio exports were skipped", yellow=True)
    excess = getattr(config, "_surfvar_skip_excess", None)
    if excess:
        terminalreporter.write_line("CI: more tests skipped than tests/conftest.py ALLOWED_SKIPS allows "
                                    "(the run fails):", red=True, bold=True)
        for line in excess:
            terminalreporter.write_line("  " + line, red=True)

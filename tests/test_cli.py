"""The command-line package and the invert run files the library writes for it.

Truths: each command's function lives in the module named after it, in the order ``surfvar
--help`` has always listed them (a labelled regression pin); ``fmt`` against Python's own
``format`` for finite values and the stated rules for None, NaN and ±inf; the progress bars
write nothing unless stderr is a terminal; ``invert.yaml`` and ``invert_maps.csv`` read back equal
to the arrays of the result that wrote them, and each method's recovered wavefront matches the
prescribed one it was solved for.
"""
from __future__ import annotations

import io
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import yaml

from surfvar.cli import app, fmt
from surfvar.cli.common import ProgressBars

COMMANDS = ["trace", "plugins", "analyze", "invert", "report", "montecarlo", "compare", "export", "check", "spec",
            "import"]


def test_each_command_lives_in_its_own_module_in_help_order():
    # regression pin: the order `surfvar --help` has always listed the commands in
    assert [c.name for c in app.registered_commands] == COMMANDS
    for c in app.registered_commands:
        module = "import_" if c.name == "import" else c.name
        assert c.callback.__module__ == f"surfvar.cli.{module}", c.name


def test_python_m_surfvar_cli_lists_every_command():
    r = subprocess.run([sys.executable, "-m", "surfvar.cli", "--help"], capture_output=True, text=True,
                       env=dict(os.environ, COLUMNS="120"))
    assert r.returncode == 0, r.stderr
    listed = [ln.split()[1] for ln in r.stdout.splitlines() if ln.startswith("│ ") and ln.split()[1] in COMMANDS]
    assert listed == COMMANDS


@pytest.mark.parametrize("value, spec, kw, text", [
    (None, ".4g", {}, "-"),
    (math.nan, ".4g", {}, "-"),
    (math.inf, ".4g", {}, "inf"),
    (-math.inf, ".4g", {}, "-inf"),
    (math.inf, ".4g", {"inf": False}, "-"),
    (np.float64(-math.inf), ".2e", {"inf": False}, "-"),
    (1.0 / 3.0, ".4g", {}, "0.3333"),
    (np.float32(2.5), ".3f", {}, "2.500"),
    (12345678, ".6g", {}, "1.23457e+07"),
    (0.8125, ".1%", {}, "81.2%"),
    ("n/a", ".4g", {}, "n/a"),
])
def test_fmt(value, spec, kw, text):
    assert fmt(value, spec, **kw) == text


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_bars_are_inert_off_a_terminal(monkeypatch):
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    bars = ProgressBars(True, columns=("done/total",))
    assert bars.callback(lambda *a: None) is None
    with bars:
        bars.update("band 0:1", completed=3, total=10)
        bars.restart("band 0:1", 10)
    assert sys.stderr.getvalue() == ""
    # and disabled (e.g. for --json) even on a terminal
    monkeypatch.setattr(sys, "stderr", _Terminal())
    assert ProgressBars(False).callback(print) is None


def test_progress_bars_draw_on_a_terminal(monkeypatch):
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    bars = ProgressBars(True, columns=("done/total", "trials", "f1 {task.fields[f1]}"), fields={"f1": "-"})
    cb = bars.callback(lambda label, done, total: bars.update(label, completed=done, total=total))
    assert cb is not None
    with bars:
        cb("band 0:1", 3, 10)
        cb("band 0:1", 7, 10)
    out = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", term.getvalue())      # without the colour codes
    assert "band 0:1" in out and "7/10 trials" in out and "f1 -" in out


def test_invert_run_dir_files_round_trip(tmp_path):
    import surfvar
    from surfvar.analysis.invert import summary

    res = surfvar.invert("single-freeform", 2, rms=0.5, terms=15, max_term=8, pupil="polar:8x4",
                         run_dir=tmp_path / "inv")
    # the summary leaves the result whole (the maps stay in it) and drops only the arrays
    for m in res["methods"].values():
        assert isinstance(m["recovered"], np.ndarray)
    doc = yaml.safe_load((tmp_path / "inv" / "invert.yaml").read_text(encoding="utf-8"))
    assert doc == summary(res)
    assert "px" not in doc and all("recovered" not in m for m in doc["methods"].values())
    # the CSV holds the result's arrays exactly (repr round trip), one row per pupil point
    lines = (tmp_path / "inv" / "invert_maps.csv").read_text(encoding="utf-8").splitlines()
    assert lines[0] == "px,py,weights,prescribed_waves,realray_waves,normal_waves"
    table = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    expected = np.column_stack([res["px"], res["py"], res["weights"], res["prescribed"],
                                res["methods"]["real-ray"]["recovered"],
                                res["methods"]["normal-projection"]["recovered"]])
    assert np.array_equal(table, expected)
    # both methods recover the prescribed wavefront to well under 1 % of its 0.5 wave RMS
    for col in (4, 5):
        assert np.sqrt(np.average((table[:, col] - table[:, 3]) ** 2, weights=table[:, 2])) < 5e-3

"""What a run folder and the command line say is what holds (issue 24, items 1, 2, 10, 12).

* one run per folder: a second `surfvar analyze` with other inputs into the same folder leaves only
  its own bands, maps, forward checks and figures (the issue's two commands), and `surfvar report`
  reads only the bands summary.yaml lists;
* a second `--surface` is refused in one line (exit 2) instead of being dropped;
* a paper envelope that can exceed W, and a band for which no envelope exists, exit 3 with a line
  that says why;
* small things: an untitled .seq is named after its file, "1 field", glass warnings printed once.

The mirror of ../shared/lenses/optiland/mirror.seq is analysed on its axis field with a small ray
set (`--fields 0,0 --pupil polar:12x8 --terms 15`), which the determinedness check accepts.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"
MIRROR = LENSES / "optiland" / "mirror.seq"
FAST = ["--fields", "0,0", "--pupil", "polar:12x8", "--terms", "15"]
CLI = [sys.executable, "-m", "surfvar.cli"]

needs_mirror = pytest.mark.skipif(not MIRROR.is_file(), reason=f"{MIRROR} not found (../shared/lenses)")


def run_cli(args, cwd):
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=600,
                          env=env)


def _files(d: Path) -> set[str]:
    return {p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file()}


@needs_mirror
def test_another_run_in_the_folder_is_removed_after_the_analysis(tmp_path):
    """The library call (no figures drawn: the figures another run left are planted), fast."""
    import surfvar
    from surfvar.analysis.tolerance import analyze

    system = surfvar.load(str(MIRROR))
    run = tmp_path / "run"
    kw = dict(fields="0,0", pupil="polar:12x8", terms=15, run_dir=run, source=str(MIRROR))
    analyze(system, 1, 0.7, ["2:4", "6:8"], **kw)
    figs = run / "figures"
    figs.mkdir()
    planted = ["variation_slope_6_8", "zernike_slope_2_4", "sweep", "layout", "slope_6_8_trials", "traditional_trials"]
    for n in planted + ["mine"]:
        (figs / f"{n}.png").write_bytes(b"png")
    (run / "report.html").write_text("<html>the first run</html>")
    res = analyze(system, 1, 0.9, ["2:4"], **kw)
    removed = {p.relative_to(run).as_posix() for p in res.removed}
    assert {"bands/slope_6_8.yaml", "maps/slope_6_8.csv", "forward/slope_6_8.csv", "report.html"} <= removed
    assert {f"figures/{n}.png" for n in planted} <= removed
    files = _files(run)
    assert files == {"summary.yaml", "sweep.csv", "bands/slope_2_4.yaml", "forward/slope_2_4.csv", "figures/mine.png"}


@pytest.mark.slow
@needs_mirror
def test_a_reused_run_folder_ends_holding_only_the_current_run(tmp_path):
    run = tmp_path / "runs" / "stale"
    first = run_cli(["analyze", MIRROR, "--surface", "1", "--threshold", "0.7", "--band", "2:4", "--band", "6:8",
                     *FAST, "-o", run], tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    before = _files(run)
    assert {"bands/slope_6_8.yaml", "maps/slope_6_8.csv", "forward/slope_6_8.csv", "figures/variation_slope_6_8.png",
            "figures/sweep.png", "maps/slope_2_4.csv"} <= before
    (run / "notes.txt").write_text("the user's own file\n")            # not of the schema: kept
    (run / "figures" / "my_sketch.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    second = run_cli(["analyze", MIRROR, "--surface", "1", "--threshold", "0.9", "--band", "2:4", *FAST, "-o", run],
                     tmp_path)
    assert second.returncode == 0, second.stderr[-2000:]
    assert f"{run} held another run: removed" in second.stderr and "the folder now holds this run only" in second.stderr
    summary = yaml.safe_load((run / "summary.yaml").read_text(encoding="utf-8"))
    assert summary["inputs"]["threshold_waves"] == 0.9
    assert [b["band"]["lo"] for b in summary["bands"]] == [2.0] and summary["bands"][0]["stats"]["unbounded"]
    after = _files(run)
    # nothing of band 6:8 or of the bounded 2:4 map is left; the unbounded band has no map
    assert not any("6_8" in f for f in after), sorted(after)
    assert "maps/slope_2_4.csv" not in after and "figures/variation_slope_2_4.png" not in after
    assert "figures/sweep.png" not in after                              # one band: no sweep figure
    assert {"summary.yaml", "bands/slope_2_4.yaml", "forward/slope_2_4.csv", "report.html", "notes.txt",
            "figures/my_sketch.png", "figures/forward_slope_2_4.png", "figures/sense.png"} <= after
    band = yaml.safe_load((run / "bands" / "slope_2_4.yaml").read_text(encoding="utf-8"))
    assert band["inputs_hash"] == summary["provenance"]["inputs_hash"]
    # surfvar report reads only the bands summary.yaml lists, and draws only their figures
    page = (run / "report.html").read_text(encoding="utf-8")
    assert "band-slope_6_8" not in page and "6–8 µrad" not in page
    rep = run_cli(["report", run], tmp_path)
    assert rep.returncode == 0 and "6_8" not in rep.stdout and not any("6_8" in f for f in _files(run))


@pytest.mark.slow
@needs_mirror
def test_the_same_inputs_keep_their_finished_bands_and_a_stale_montecarlo_is_dropped(tmp_path):
    from surfvar.analysis.rundir import RunDir

    run = tmp_path / "run"
    args = ["analyze", MIRROR, "--surface", "1", "--threshold", "0.7", *FAST, "-o", run, "--no-figures"]
    assert run_cli(args + ["--band", "2:4", "--band", "6:8"], tmp_path).returncode == 0
    mc = run_cli(["montecarlo", run, "--trials", "16", "--jobs", "1", "--no-figures"], tmp_path)
    assert mc.returncode == 0, mc.stderr[-2000:]
    doc = yaml.safe_load(RunDir(run).montecarlo_yaml.read_text(encoding="utf-8"))
    h = yaml.safe_load(RunDir(run).summary.read_text(encoding="utf-8"))["provenance"]["inputs_hash"]
    assert doc["analysis_inputs_hash"] == h
    # the same inputs, one band fewer: the other band's file stays as a resume cache, its map goes,
    # the Monte Carlo of these inputs stays
    r = run_cli(args + ["--band", "2:4"], tmp_path)
    assert r.returncode == 0 and "resumed 1 band(s)" in r.stderr
    files = _files(run)
    assert "bands/slope_6_8.yaml" in files and "maps/slope_6_8.csv" not in files and "forward/slope_6_8.csv" not in files
    assert "montecarlo.yaml" in files and "montecarlo/slope_2_4_trials.csv" in files
    # other inputs: the Monte Carlo made for the first analysis is removed with its trials
    r = run_cli(args[:5] + ["0.75", *args[6:], "--band", "2:4"], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    files = _files(run)
    assert "montecarlo.yaml" not in files and not any(f.startswith("montecarlo/") for f in files)
    assert "bands/slope_6_8.yaml" not in files


def test_the_worst_errors_retraced_go_with_the_analysis_they_checked(tmp_path):
    """``--sampler worst`` writes montecarlo/worst_errors.yaml and <key>_worst.csv (wip-mcspeed);
    one run per folder (wip-report) drops them with the rest of the Monte Carlo when the analysis
    changes, and keeps them for the same inputs; the yaml's analysis_inputs_hash decides, as
    montecarlo.yaml's does."""
    from surfvar.analysis.rundir import RunDir

    rd = RunDir(tmp_path / "run")
    rd.montecarlo.mkdir(parents=True)
    worst = [rd.worst_errors_yaml, rd.worst_csv("slope_2_4"), rd.worst_csv("slope_6_8")]
    for p in worst[1:]:
        p.write_text("error,worst_pv_waves\n0,0.5\n")
    notes = rd.montecarlo / "my_worst.csv"                  # not of the schema: never listed
    notes.write_text("mine\n")

    def stale(made_for, previous):
        rd.worst_errors_yaml.write_text(yaml.safe_dump({"kind": "worst-errors", "analysis_inputs_hash": made_for}))
        return set(rd.stale_files(["slope_2_4"], "h1", previous))

    assert not set(worst) & stale("h1", "h1")               # the same analysis: kept
    assert set(rd.worst_files()) == set(worst)
    assert set(worst) <= stale("h0", "h1")                  # made for other inputs
    assert set(worst) <= stale("h1", "h0")                  # a re-analysis with other inputs
    assert notes not in stale("h0", "h0")


def test_a_second_surface_is_refused_in_one_line(tmp_path):
    r = run_cli(["analyze", "two-mirror", "--surface", "M1", "--surface", "M2", "--threshold", "0.6", "--band", "1:2",
                 "-o", tmp_path / "run"], tmp_path)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert "--surface given 2 times (M1, M2)" in lines[0] and "one surface per run" in lines[0]
    assert not (tmp_path / "run" / "summary.yaml").exists()


@needs_mirror
def test_a_paper_envelope_that_can_exceed_W_exits_3_and_says_why(tmp_path):
    run = tmp_path / "paper"
    r = run_cli(["analyze", MIRROR, "--surface", "1", "--threshold", "0.8", "--band", "2:4", "--envelope", "paper",
                 *FAST, "-o", run, "--no-figures"], tmp_path)
    assert r.returncode == 3, (r.stdout[-2000:], r.stderr[-2000:])
    bd = yaml.safe_load((run / "summary.yaml").read_text(encoding="utf-8"))["bands"][0]
    env = bd["stats"]["envelope_worst_pv_waves"]
    assert env > 0.8 and bd["stats"]["trusted"] is False
    assert (f"warning: band 2:4 is not to be trusted: envelope: a surface lying between the upper and lower maps can "
            f"reach {env:.4f} λ PV") in " ".join(r.stdout.split())
    assert "exit status 3" in r.stdout


@needs_mirror
def test_a_band_without_envelope_exits_3_and_names_the_smallest_W(tmp_path):
    import surfvar

    run = tmp_path / "none"
    r = run_cli(["analyze", MIRROR, "--surface", "1", "--threshold", "0.3", "--band", "2:4", *FAST, "-o", run,
                 "--no-figures"], tmp_path)
    assert r.returncode == 3, (r.stdout[-2000:], r.stderr[-2000:])
    st = yaml.safe_load((run / "summary.yaml").read_text(encoding="utf-8"))["bands"][0]["stats"]
    assert st["envelope_exists"] is False and st["trusted"] is False
    # the on-axis field of a rotationally symmetric mirror has no tilt to remove: its best-tilt PV
    # is the tracer's PV to chief, here on the guarantee's check pupil (twice as dense); the
    # smallest W adds at most the margins for the band's steepest slopes
    pv = surfvar.trace(surfvar.load(str(MIRROR)), fields="0,0", pupil="polar:24x16").results[0].pv
    w_min = st["smallest_threshold_waves"]
    assert pv - 1e-9 <= w_min <= pv + st["margin_max_waves"] + 1e-9
    assert st["margin_max_waves"] > 0
    text = " ".join(r.stdout.split())
    assert (f"no envelope: the nominal system with its margins for the band's steepest slopes reaches {w_min:.4f} λ PV "
            "on the best-tilt reference") in text
    assert f"the smallest W for which an envelope exists is {w_min:.4f} λ" in text


@needs_mirror
def test_an_untitled_seq_is_named_after_its_file_and_one_field_is_singular(tmp_path):
    import surfvar

    assert "TIT" not in MIRROR.read_text().upper()          # the premise: the file has no TITLE
    assert surfvar.load(str(MIRROR)).name == "mirror"
    r = run_cli(["analyze", MIRROR, "--surface", "1", "--threshold", "0.7", "--band", "2:4", *FAST,
                 "-o", tmp_path / "r", "--no-figures"], tmp_path)
    assert r.returncode == 0
    head = " ".join(r.stdout.split())
    assert head.startswith("mirror surface 1") and "1 field × 97 rays" in head and "1 fields" not in head


def test_glass_substitution_is_said_once_and_never_as_a_raw_warning(tmp_path):
    """LASF9 (an obsolete SCHOTT glass no source has) replaced by its successor: the importer's
    summary, its per-glass note and its Python warning all say it; the command prints it once."""
    from test_glass_sources import _zmx

    r = run_cli(["trace", _zmx(tmp_path, g1="LASF9"), "--glass-substitute", "successor", "--fields", "0,0"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr and "warnings.warn" not in r.stderr and ".py:" not in r.stderr
    said = [ln for ln in r.stderr.splitlines() if "LASF9" in ln]
    assert len(said) == 1 and said[0].startswith("warning: GLASS SUBSTITUTION:"), r.stderr
    assert "LASF9 -> N-LASF9" in said[0] and "successor" in said[0]

"""report.html: the page an engineer sends on.

Truths: every number the page shows in a band's results table is the number of summary.yaml /
montecarlo.yaml it claims to be (a round trip through the page); the page references nothing
outside itself (every image a PNG data URI that decodes to a PNG); and a real browser (headless
Chromium, where installed) loads every image, finds the results tables and fits the page to a
1400 px window. The screenshot it takes is saved (path printed; also copied into
$SURFVAR_SCREENSHOT_DIR when that is set).
"""
from __future__ import annotations

import base64
import copy
import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from surfvar.plots.common import fmt


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    import surfvar
    from surfvar.cli.report import report_run

    d = tmp_path_factory.mktemp("report") / "run"
    # band 50:60 forces surfaces whose own PV exceeds W: the page must warn about it
    surfvar.analyze("two-mirror", "M2", 0.6, ["0:0.5", "50:60"], envelope="paper", run_dir=d, fields="grid:3x3", pupil="polar:16x6",
                    terms=28)
    surfvar.montecarlo(d, trials=20, jobs=1, figures=False)     # report_run draws them
    report_run(d, quiet=True)
    return d


def _page(run) -> str:
    return (run / "report.html").read_text(encoding="utf-8")


def test_report_is_one_self_contained_file(run):
    text = _page(run)
    assert "<script" not in text and "http://" not in text and "https://" not in text
    srcs = re.findall(r'<img src="([^"]+)"', text)
    # layout, footprint, nominal field map, the surface's local frame; per band maps, forward,
    # Zernike, Monte Carlo; the sweep
    assert len(srcs) == 4 + 2 * 4 + 1
    for s in srcs:
        assert s.startswith("data:image/png;base64,")
        assert base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "figure not found" not in text


def test_report_top_states_the_question_and_each_bands_numbers(run):
    text = _page(run)
    summary = yaml.safe_load((run / "summary.yaml").read_text(encoding="utf-8"))
    mc = yaml.safe_load((run / "montecarlo.yaml").read_text(encoding="utf-8"))
    top = text[:text.index("<h2")]                        # what is above the first section heading
    assert "two-mirror — surface 3 (M2): tolerance bands" in top
    assert "W = 0.6 λ PV" in top and "0–0.5 µrad, 50–60 µrad" in top
    assert "9 fields (grid:3x3) × 97 rays (polar:16x6)" in top
    # the nominal PV stated with its reference (a paper run's bands are on the fixed one)
    nom = summary["nominal_pv_by_reference"]["fixed"]
    assert f"nominal max PV {fmt(nom['max'], 4)} λ on the fixed reference (to chief)" in top
    # the sign as material, once at the top
    sense = summary["surface_sense"]
    assert sense["upper"] in top and "Sign as material" in top
    ok, bad = summary["bands"]
    # both paper envelopes can exceed W (first order): flagged; the steep band's surfaces too
    assert not ok["stats"]["trusted"] and not bad["stats"]["trusted"]
    assert ok["warnings"][0].startswith("envelope: ") and len(bad["warnings"]) == 3
    warns = re.findall(r'<div class="warn"><b>Band ([^<]+) is not to be trusted:</b><ul>(.*?)</ul></div>', top)
    assert [w[0] for w in warns] == ["0–0.5 µrad", "50–60 µrad"]
    for w, bd in zip(warns, (ok, bad)):
        assert [html.unescape(r) for r in re.findall(r"<li>(.*?)</li>", w[1])] == bd["warnings"]
    cards = re.findall(r'<div class="card[^"]*">(.*?)</table></div>', top, re.S)
    assert len(cards) == 2 and all("NOT TRUSTED" in c for c in cards)
    for card, bd, m in zip(cards, summary["bands"], mc["bands"]):
        st = bd["stats"]
        # named for what they are: the envelope's mean width and its range, not a "variation RMS"
        assert "variation RMS" not in card and "variation PV" not in card
        assert f"mean width (upper − lower)</td><td class=\"v\">{fmt(st['width_mean_um'], 4)} µm" in card
        assert f"width range (max − min)</td><td class=\"v\">{fmt(st['width_range_um'], 4)} µm" in card
        assert st["width_mean_um"] == st["variation_mean_um"] and st["width_range_um"] == st["variation_pv_um"]
        assert f"{fmt(st['loosest_um'], 4)} µm" in card and f"{fmt(st['tightest_um'], 4)} µm" in card
        up, lo = bd["sides"]["upper"], bd["sides"]["lower"]
        assert f"{fmt(up['slope_rms_eq8_urad'], 4)} / {fmt(lo['slope_rms_eq8_urad'], 4)} µrad" in card
        assert f"{fmt(up['slope_rms_eq6_urad'], 4)} / {fmt(lo['slope_rms_eq6_urad'], 4)} µrad" in card
        assert f"{fmt(up['forward_max_pv_waves'], 4)} / {fmt(lo['forward_max_pv_waves'], 4)} λ" in card
        assert f"{fmt(st['envelope_worst_pv_waves'], 4)} λ <small>fixed reference (first order)" in card
        # never a rate without its count and interval
        lo_i, hi_i = m["yield_trials_interval"]
        assert (f"{100 * m['yield_trials']:.1f} % <small>({m['passing_trials']} of {m['trials']}; 95 % CI "
                f"{100 * lo_i:.1f}–{100 * hi_i:.1f} %)</small>") in card
        assert f"{m['reference']} reference" in card
    # the forward PV above W is marked bad in the failing band's table
    assert re.search(r'forward max PV \(upper / lower\)</td><td class="v bad">', cards[1])
    # inputs and provenance after the figures, in the page itself (printed: a shop needs them);
    # only the flattened summary.yaml is collapsed (and left out of print)
    assert text.index('<section class="raw" id="raw">') > text.rindex("<figure")
    raw = text[text.index('<section class="raw" id="raw">'):text.index("</section>")]
    assert summary["provenance"]["inputs_hash"] in raw and summary["inputs"]["system_sha256"] in raw
    css = text[text.index("@media print"):]
    assert "details{display:none}" in css and "section.raw{" in css and "section.raw{display:none" not in css
    # the guarantee's conditions (here: no guarantee) are stated under each band
    assert text.count("<h3>What this result holds under</h3>") == 2 and "none: the paper" in text


def test_report_renders_the_guaranteed_envelope_keys(run, tmp_path):
    from surfvar import plots

    summary = yaml.safe_load((run / "summary.yaml").read_text(encoding="utf-8"))
    mc = yaml.safe_load((run / "montecarlo.yaml").read_text(encoding="utf-8"))
    s = copy.deepcopy(summary)
    a, b = s["bands"]
    a["stats"].update(envelope="guaranteed", unbounded=True, worst_pv_waves=0.4123)
    b["stats"].update(envelope="guaranteed", unbounded=False, variation_rms_um=0.1357, loosest_um=0.2468,
                      tightest_um=0.0123, worst_pv_waves=0.6031, worst_pv_first_order_waves=0.5999,
                      alignment="piston-tilt", reference="best-tilt", class_worst_pv_waves=1.234,
                      slope_star_urad=0.72, threshold_prime_waves=0.61, constant_tolerance_t0_um=0.0369)
    b["stats"].update(width_mean_um=0.1357, worst_pv_field=[0.25, -0.5], conditions={"second order": "bounded",
                                                                                   "margin_waves": 0.012})
    b["error_class"] = {"cap": "slope", "cap_value": 60e-6, "terms": list(range(3, 28)), "band_kind": "slope"}
    s["nominal_pv_by_reference"]["best-tilt"] = {"max": 0.4012, "mean": 0.3, "worst_field": [0.5, 0.5]}
    m = copy.deepcopy(mc)
    m["bands"][0].update(escape_rate=0.0, escape_rate_interval=[0.0, 0.0018], acceptance_rate=0.4, sampler="worst",
                         accepted_trials=8, escaped_trials=0, trials=20, process_yield=0.65)
    page = plots.run_report(tmp_path, s, {"bands": {}}, m)
    text = page.read_text(encoding="utf-8")
    top = text[:text.index("<h2")]
    # a band of this version: the certified bound, the class's own words, σ and the largest margin
    s2 = copy.deepcopy(s)
    s2["bands"][1]["stats"].update(worst_pv_certified_waves=0.5998, scale_sigma=1.0219, margin_max_waves=0.0172)
    s2["bands"][1]["error_class"] = {"name": "slope-max", "words": {"summary": "max slope ≤ 60 µrad over the hull",
                                                                    "definition": "|∇e| ≤ S at every point"}}
    top2 = plots.run_report(tmp_path / "v2", s2, {"bands": {}}, m).read_text(encoding="utf-8")
    top2 = top2[:top2.index("<h2")]
    assert ("certified ≤ 0.5998 λ: first order plus the margins, every check ray; worst field (0.25°, -0.5°)"
            in top2)
    assert "max slope ≤ 60 µrad over the hull" in top2 and "|∇e| ≤ S at every point" in top2
    assert "1.022" in top2 and "0.0172 λ" in top2
    assert "Any error of this band passes: worst PV 0.4123 λ ≤ W 0.6 λ" in top
    assert "there is no envelope to draw" in text
    assert "guaranteed (every admissible error inside passes)" in top
    assert "0.1357 µm" in top and "0.2468 µm" in top and "0.0123 µm" in top
    assert ("0.6031 λ <small>best-tilt reference</small> <small>(real rays, the adversarial search; certified first "
            "order ≤ 0.5999 λ; worst field (0.25°, -0.5°))</small>") in top
    assert "SlopeRMS ≤ 60 µrad" in top and "best-tilt reference" in top and "1.234 λ" in top
    assert "± 0.0369 µm" in top and "0.61 λ" in top
    # the nominal on the band's reference, beside the band's PVs
    assert "0.4012 λ <small>best-tilt reference</small> <small>at field (0.5°, 0.5°)</small>" in top
    # a guaranteed band has no upper/lower solves: no "converged no / no" or SlopeRMS-of-the-sides rows
    assert "converged (upper / lower)" not in top and "SlopeRMS Eq. 8 (upper / lower)" not in top
    # acceptance, escape and process yield together, each with its count and interval
    from surfvar.analysis.readout import rate

    acc, pro = rate(8, 20)["interval"], rate(13, 20)["interval"]
    assert f"40.0 % <small>(8 of 20; 95 % CI {100 * acc[0]:.1f}–{100 * acc[1]:.1f} %)</small>" in top
    assert "0.00 % <small>(0 of 8; 95 % CI 0.00–0.18 %)</small>" in top
    assert f"65.0 % <small>(13 of 20; 95 % CI {100 * pro[0]:.1f}–{100 * pro[1]:.1f} %)</small>" in top
    assert ">worst<" in top
    # the guarantee's conditions, with a later version's own entries rendered as they come
    cond = text[text.index('id="band-slope_50_60"'):]
    cond = cond[:cond.index("</table>")]
    for k in ("claim", "order", "basis", "class", "alignment", "ray set", "second order", "margin_waves"):
        assert f'<td class="k">{k}</td>' in cond, k
    assert "25 basis terms" in cond and "at most 60 µrad" in cond and "grid:3x3" in cond and "polar:16x6" in cond
    # a summary without any of these keys (the run's own) renders too: checked by the fixture


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        p = shutil.which(name)
        if p:
            return p
    return None


FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--no-first-run", "--hide-scrollbars"]

CHECK = """<script>
window.addEventListener('load', function () {
  var im = document.images, bad = [];
  for (var i = 0; i < im.length; i++) { if (!(im[i].complete && im[i].naturalWidth > 0)) bad.push(i); }
  var d = document.createElement('pre'); d.id = 'surfvar-check';
  d.textContent = JSON.stringify({images: im.length, bad: bad,
    tables: document.querySelectorAll('table.kv').length, warnings: document.querySelectorAll('.warn').length,
    width: document.documentElement.scrollWidth});
  document.body.appendChild(d);
});
</script>"""


def test_report_in_headless_chromium(run, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("headless Chromium not found (Debian: apt-get install chromium); report.html not rendered")
    text = _page(run)
    check = tmp_path / "check.html"
    check.write_text(text.replace("</body>", CHECK + "</body>"), encoding="utf-8")
    base = [exe, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1400,1000"]
    r = subprocess.run(base + ["--virtual-time-budget=10000", "--dump-dom", check.as_uri()], capture_output=True,
                       text=True, timeout=180)
    m = re.search(r'<pre id="surfvar-check">(.*?)</pre>', r.stdout, re.S)
    assert m, (r.returncode, r.stderr[-2000:])
    got = json.loads(html.unescape(m.group(1)))
    n_img = len(re.findall(r"<img ", text))
    assert got["images"] == n_img and got["bad"] == []
    assert got["tables"] == 2 * 2                         # a results table per band, at the top and in its section
    assert got["warnings"] >= 2
    assert got["warnings"] >= 1
    assert got["width"] <= 1400                           # no horizontal scrolling at 1400 px
    shot = tmp_path / "report_first_screen.png"
    r = subprocess.run(base + [f"--screenshot={shot}", (run / "report.html").as_uri()], capture_output=True,
                       text=True, timeout=180)
    assert shot.is_file() and shot.stat().st_size > 50_000, r.stderr[-2000:]
    from matplotlib.image import imread

    img = imread(shot)
    assert img.shape[:2] == (1000, 1400)
    assert len({tuple(px) for px in (img[::7, ::7, :3] * 255).astype(int).reshape(-1, 3)}) > 50   # not blank
    print(f"report screenshot: {shot}")
    out = os.environ.get("SURFVAR_SCREENSHOT_DIR")
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(out) / shot.name)


# ---------------------------------------------------------------------------------------------
# the report's new figures
# ---------------------------------------------------------------------------------------------

def test_zernike_fit_recovers_known_coefficients_on_a_partial_footprint(tmp_path):
    import numpy as np

    from surfvar import plots
    from surfvar.plots.zernike import fit_zernike
    from surfvar.zernike import zernike_terms

    fp = (2.0, -1.0, 10.0)
    g = np.linspace(-12, 12, 61)
    X, Y = np.meshgrid(g, g)
    inside = (np.hypot(X - fp[0], Y - fp[1]) <= fp[2]) & (Y < 5.0)      # a circle cut by a chord
    rng = np.random.default_rng(4)
    cu, cl = rng.normal(size=15), rng.normal(size=15)
    Z, _, _ = zernike_terms((X.ravel() - fp[0]) / fp[2], (Y.ravel() - fp[1]) / fp[2], 15, derivatives=False)
    up = np.where(inside.ravel(), Z @ cu, np.nan)
    lo = np.where(inside.ravel(), Z @ cl, np.nan)
    c, res = fit_zernike(X, Y, up, fp, 15)
    np.testing.assert_allclose(c, cu, atol=1e-9)
    assert res < 1e-9
    import pandas as pd

    pd.DataFrame(dict(x_mm=X.ravel(), y_mm=Y.ravel(), upper_um=up, lower_um=lo, variation_um=up - lo)).to_csv(
        tmp_path / "map.csv", index=False)
    out = plots.zernike_bars(tmp_path / "map.csv", tmp_path / "z.png", fp, n_terms=15)
    assert out.is_file() and out.stat().st_size > 20_000


def test_forward_pv_draws_and_refuses_a_bad_threshold(tmp_path):
    import pandas as pd

    from surfvar import plots
    from surfvar.errors import InputError

    rows = [dict(field_x=0.0, field_y=y, side=s, pv_waves=pv, rms_waves=pv / 4)
            for y, pvu, pvl in ((0.0, 0.3, 0.31), (0.5, 0.7, 0.2)) for s, pv in (("upper", pvu), ("lower", pvl))]
    pd.DataFrame(rows).to_csv(tmp_path / "f.csv", index=False)
    out = plots.forward_pv(tmp_path / "f.csv", tmp_path / "f.png", 0.6, nominal_pv=[0.25, 0.26])
    assert out.is_file() and out.stat().st_size > 20_000
    with pytest.raises(InputError, match="threshold"):
        plots.forward_pv(tmp_path / "f.csv", tmp_path / "g.png", 0.0)

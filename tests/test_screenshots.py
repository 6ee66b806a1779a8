"""Issue 12: the report and the Rerun web viewer as a person sees them, in headless Chromium.

The report: first screen (the verdict box is drawn and coloured), every figure decoded, for 2 and 84 channels.
The viewer: a small recording with a seizure and a steering problem, served by ``rerun --serve-web --bind
127.0.0.1`` and drawn with software WebGL; most panels must show coloured content (lines, heatmaps), the orange
seizure bracket must be drawn, and the steering tab, sent as the active layout, must show its trajectories.
``make demo-screenshots`` takes the full set on the real recordings (tests/demo_screenshots.py).
Skipped, saying why, without Chromium.
"""

import numpy as np
import pytest

from browser import chromium_browser
from ecogsteer.viz import report as R
from ecogsteer.pipeline.run import run_pipeline
from ecogsteer.viz.rerun import default_blueprint
from test_pipeline_runs import write_edf
from test_report_truth import _estimates, _ok_steering
from webviewer import (colour_pixels, panel_stats, report_screenshots, screenshot_rrd,
                       viewer_browser)

BRACKET = (213, 94, 0)
BAD = (251, 234, 234)  # the background of a "worse than persistence" line of the first screen


@pytest.mark.parametrize("n", [2, 84])
def test_report_first_screen_and_figures(tmp_path, n):
    est = _estimates(n=n, W=16)
    names = est["channels"]
    rng = np.random.default_rng(n)
    models = {k: {"alpha": np.full(n, a), "A": 0.02 * rng.standard_normal((n, n)) - 0.3 * np.eye(n),
                  "t_start": t0, "t_stop": t0 + 4.0, "windows": list(range(int(t0), int(t0) + 4))}
              for k, a, t0 in (("pre", 0.5, 2.0), ("ictal", 0.7, 10.0))}
    models["stability"] = {k: [{"test": "reed_one_step", "stable": True, "measure": 0.7}] for k in ("pre", "ictal")}
    sig = {"data": 40 * rng.standard_normal((1600, n)), "sfreq": 100.0, "channels": names, "t0": 0.0}
    html = R.build_report(tmp_path / "r.html", title=f"{n} channels", estimates=est, models=models, signals=sig,
                          steering=[_ok_steering(n=n)],
                          recording={"channels": names, "sfreq": 400.0, "onset": 8.0, "soz_channels": names[:1]})
    with chromium_browser() as b:
        first, height, widths, text = report_screenshots(b, html, tmp_path / "first.png", tmp_path / "full.png")
    assert widths and all(w > 0 for w in widths)  # every figure decoded
    assert len(widths) == 4  # raw traces, α(t), the A matrices, the steering run
    assert colour_pixels(first, BAD, tol=6) > 2000  # the red verdict box is on the first screen
    assert text.index("The models predict held-out samples worse than persistence") < text.index(R.STATUS_TEXT["ok"])


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("shots")
    write_edf(d / "rec.edf", seed=2, onset=14.0)
    (d / "p.toml").write_text("name = 'shots'\n[[recordings]]\npath = 'rec.edf'\n[select]\npre = -6.0\n"
                              "ictal = 6.0\n[sensitivity]\nenabled = false\n"
                              "[[steer]]\nname = 'pre_to_ictal'\nsource = 'selected'\nhorizon = 30\n"
                              "[output]\nrerun = 'save'\nreport = false\n")
    run = run_pipeline(d / "p.toml", d / "out", progress=False, use_cache=False)
    return d / "out", run


def test_web_viewer_shows_the_recording_and_the_steering_tab(small_run, tmp_path):
    out, run = small_run
    steer = default_blueprint(**run["rerun_layout"], active_tab="steering: pre_to_ictal")
    with viewer_browser() as b:
        rec_img, steer_img = screenshot_rrd(b, out / "recording.rrd",
                                            [(tmp_path / "recording.png", None), (tmp_path / "steering.png", steer)],
                                            recording_id=run["pipeline"], log=tmp_path / "viewer.log")
    cells = panel_stats(rec_img)
    assert np.count_nonzero(cells > 0.003) >= 6, cells.round(4)  # most panels show data
    assert colour_pixels(rec_img, BRACKET, tol=45) > 40  # the seizure strokes are drawn
    assert np.mean(np.any(rec_img != steer_img, axis=-1)) > 0.08  # the layout changed to the steering tab
    cells = panel_stats(steer_img, grid=(2, 2))
    assert np.count_nonzero(cells > 0.003) >= 3, cells.round(4)  # x, u, ũ drawn on the default time line

"""Pipeline files: validation errors name the key and the file; the paper pipelines run end to end."""

import json
from pathlib import Path

import numpy as np
import pytest

from ecogsteer.cli import main
from ecogsteer.pipeline.schema import PipelineError, load_pipeline
from ecogsteer.io.results import read_steering

ROOT = Path(__file__).resolve().parents[1]


def write(tmp_path, text, name="p.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


@pytest.mark.parametrize("text,needle", [
    ("nmae = 'x'", "unknown key(s) nmae"),
    ("[windows]\nlength = -1", "[windows]: length must be > 0"),
    ("[windows]\nlenght = 1", "[windows]: unknown key(s) lenght"),
    ("[estimate]\nestimator = 'magic'", "estimator must be"),
    ("[estimate]\nmemory = 'some'", "memory must be"),
    ("[[steer]]\nsource = 'nowhere'", "source must be one of"),
    ("[[steer]]\nsource = 'topology:grid'", "unknown topology"),
    ("[[steer]]\nsource = 'selected'", "needs [[recordings]] or [simulate]"),
    ("[[recordings]]\npath = 'missing.edf'", "recording not found: missing.edf"),
    ("[output]\nrerun = 'sometimes'", "rerun must be"),
    ("[select]\npre_range = [5, 1]", "start < stop"),
    ("[[steer]]\nname = 'a'\nsource = 'paper:toy'\n[[steer]]\nname = 'a'\nsource = 'paper:toy'", "unique"),
    ("horizon = = 1", "malformed TOML"),
])
def test_errors_name_key_and_file(tmp_path, text, needle):
    f = write(tmp_path, text)
    with pytest.raises(PipelineError) as e:
        load_pipeline(f)
    assert needle in str(e.value) and str(f) in str(e.value)


def test_cli_reports_bad_pipeline_in_one_line(tmp_path, capsys):
    f = write(tmp_path, "[windows]\nlength = 'long'")
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "length must be a number" in err[0] and str(f) in err[0]


def test_shipped_pipelines_validate():
    for f in sorted((ROOT / "pipelines").glob("*.toml")):
        load_pipeline(f)


def test_paper_toy_pipeline(tmp_path):
    out = tmp_path / "toy"
    assert main(["run", str(ROOT / "pipelines" / "paper_toy.toml"), "--out", str(out), "--rerun", "off",
                 "--no-report"]) == 0
    arrays, s = read_steering(out / "toy")
    assert s["status"] == "parameters_unreachable" and s["alpha_unsteered"] == [2]
    assert "Theorem 1 fails" in s["message"] and "Theorem 2 fails" in s["message"]
    assert np.allclose(arrays["x"][-1], [5, 5, 5], atol=1e-9)
    _, q = read_steering(out / "toy_qp")
    assert q["qp"]["feasible"] and q["peak_u"] <= 10.0 + 1e-6 and q["final_error_bound"] is not None
    run = json.loads((out / "run.json").read_text())
    assert set(run["steering"]) == {"toy", "toy_qp"}


def _steer(tmp_path, body):
    (tmp_path / "x.edf").write_bytes(b"")  # the schema checks that it exists, not what it holds
    f = tmp_path / "p.toml"
    f.write_text("name = 'h'\n[[recordings]]\npath = 'x.edf'\n[[steer]]\nname = 's'\n" + body)
    return f


@pytest.mark.parametrize("body, sfreq, steps", [
    ("", 400.0, 400),                      # default: 1 s of the recording
    ("", 1000.0, 1000),
    ("horizon_seconds = 2.5\n", 400.0, 1000),
    ("horizon_seconds = 0.01\n", 40.0, 1),  # never below one step
    ("horizon = 77\n", 400.0, 77),
])
def test_steering_horizons_in_seconds(tmp_path, body, sfreq, steps):
    (spec,) = load_pipeline(_steer(tmp_path, body)).steer
    assert spec.steps(sfreq) == steps


@pytest.mark.parametrize("body, needle", [
    ("horizon = 100\nhorizon_seconds = 1.0\n", r"\[\[steer\]\] #1: give horizon \(steps\) or horizon_seconds, not both"),
    ("source = 'paper:hup64'\nhorizon_seconds = 1.0\n", "horizon_seconds needs the sampling rate"),
    ("horizon_seconds = -1.0\n", "horizon_seconds must be > 0"),
    ("horizon_seconds = 'long'\n", "horizon_seconds must be a number"),
    ("source = 'paper:toy'\nsweep = true\n", "sweep .horizons of 0.1 to 10 s. needs the sampling rate"),
    ("sweep = 'yes'\n", "sweep must be true or false"),
])
def test_steering_horizon_seconds_errors_name_the_key(tmp_path, body, needle):
    with pytest.raises(PipelineError, match=needle):
        load_pipeline(_steer(tmp_path, body))


def test_paper_sources_keep_their_horizons(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("name = 'h'\n[[steer]]\nname = 'a'\nsource = 'paper:toy'\n[[steer]]\nname = 'b'\n"
                 "source = 'paper:hup64'\n[[steer]]\nname = 'c'\nsource = 'topology:erdos_renyi'\n")
    assert [s.steps() for s in load_pipeline(f).steer] == [150, 100, 60]

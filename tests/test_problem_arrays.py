"""Problems whose arrays live in an ``.npz`` beside the file, and what ``ecogsteer steer`` loads (issue 23).

The arrays file is checked against the inline form written by the same
problem (every array equal, bit for bit); the refusals name the file and the
key.  Which modules a ``steer`` process imports is read from a fresh
interpreter's ``sys.modules``, not timed.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ecogsteer.core.model import DTLFON
from ecogsteer.core.problem import (ARRAY_KEYS, INLINE_CHANNELS, ProblemError, SteeringProblem, load_problem,
                                    write_problem)

ROOT = Path(__file__).resolve().parents[1]


def _problem(n, seed=0, T=20):
    rng = np.random.default_rng(seed)
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.5 * np.eye(n) + 0.1 * rng.normal(size=(n, n)) / np.sqrt(n))
    return SteeringProblem(net, rng.uniform(0.2, 0.8, n), -0.4 * np.eye(n), rng.normal(size=n),
                           rng.normal(size=n), T, units="uV", sfreq=400.0)


def _same(p, q):
    for get in (lambda r: r.network.alpha, lambda r: r.network.A, lambda r: r.network.B, lambda r: r.alpha_d,
                lambda r: r.A_d, lambda r: r.x0, lambda r: r.xd):
        assert np.array_equal(get(p), get(q))
    assert (p.horizon, p.memory, p.method, p.units, p.sfreq, p.name) == (q.horizon, q.memory, q.method, q.units,
                                                                         q.sfreq, q.name)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_arrays_file_round_trip_equals_the_inline_problem(tmp_path, suffix):
    pr = _problem(INLINE_CHANNELS + 1)
    auto = write_problem(tmp_path / f"auto{suffix}", pr)  # above 16 channels: the .npz
    inline = write_problem(tmp_path / f"inline{suffix}", pr, arrays=False)
    assert (tmp_path / "auto.npz").is_file() and not (tmp_path / "inline.npz").exists()
    text = auto.read_text()
    assert "auto.npz" in text and "x0" not in text  # no number of the arrays left in the text
    with zipfile.ZipFile(tmp_path / "auto.npz") as zf:
        assert sorted(i.filename for i in zf.infolist()) == sorted(k + ".npy" for k in ARRAY_KEYS)
    _same(load_problem(auto), load_problem(inline))
    _same(load_problem(auto), pr)


def test_small_problems_stay_inline(tmp_path):
    path = write_problem(tmp_path / "p.toml", _problem(INLINE_CHANNELS))
    assert not (tmp_path / "p.npz").exists() and "[network]" in path.read_text()


def _with_arrays(tmp_path, text, **members):
    np.savez(tmp_path / "a.npz", **members)
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


_HEAD = 'arrays = "a.npz"\nhorizon = 5\n'
_ALL = dict(zip(ARRAY_KEYS, (np.full(2, 0.5), -0.2 * np.eye(2), np.eye(2), np.full(2, 0.5), -0.1 * np.eye(2),
                             np.ones(2), np.zeros(2))))


def test_arrays_and_text_may_be_mixed(tmp_path):
    part = {k: v for k, v in _ALL.items() if not k.startswith("state.")}
    path = _with_arrays(tmp_path, _HEAD + "[state]\nx0 = [1.0, 1.0]\nxd = [0.0, 0.0]\n", **part)
    pr = load_problem(path)
    assert pr.x0.tolist() == [1.0, 1.0] and pr.network.A.tolist() == [[-0.2, 0.0], [0.0, -0.2]]


@pytest.mark.parametrize("text, members, message", [
    (_HEAD + "[state]\nx0 = [1.0, 1.0]\n", _ALL, "state.x0 is given twice"),
    (_HEAD, {**_ALL, "network.C": np.eye(2)}, "unknown member 'network.C.npy'"),
    (_HEAD, {**_ALL, "network.A": np.array([[np.inf, 0.0], [0.0, 1.0]])}, "network.A contains non-finite"),
    (_HEAD, {**_ALL, "network.A": np.eye(3)}, "network.A must have 2 rows"),
    (_HEAD, {**_ALL, "state.x0": np.array(["a", "b"])}, "state.x0 must hold real numbers"),
    (_HEAD, {**_ALL, "state.x0": np.array([1 + 1j, 0])}, "state.x0 must hold real numbers"),
    (_HEAD, {k: v for k, v in _ALL.items() if k != "target.A"}, "missing key target.A"),
])
def test_a_bad_arrays_file_is_refused_naming_the_key(tmp_path, text, members, message):
    with pytest.raises(ProblemError, match=message.replace("(", r"\(").replace(".", r"\.")):
        load_problem(_with_arrays(tmp_path, text, **members))


def test_pickled_members_are_refused(tmp_path):
    obj = np.empty(2, dtype=object)
    obj[:] = [1.0, 2.0]
    np.savez(tmp_path / "a.npz", **{**_ALL, "state.x0": obj})
    (tmp_path / "p.toml").write_text(_HEAD)
    with pytest.raises(ProblemError, match="a.npz: cannot be read as arrays"):
        load_problem(tmp_path / "p.toml")


@pytest.mark.parametrize("name, message", [
    ("../a.npz", "must lie in the problem's folder"),
    ("/etc/a.npz", "must lie in the problem's folder"),
    ("a.txt", "must be an .npz"),
    ("b.npz", "arrays file of p.toml not found"),
])
def test_the_arrays_file_must_be_an_npz_beside_the_problem(tmp_path, name, message):
    (tmp_path / "sub").mkdir()
    np.savez(tmp_path / "a.npz", **_ALL)
    path = tmp_path / "sub" / "p.toml"
    path.write_text(f'arrays = "{name}"\nhorizon = 5\n')
    with pytest.raises(ProblemError, match=message.replace(".", r"\.")):
        load_problem(path)


def test_a_link_out_of_the_folder_is_refused(tmp_path):
    (tmp_path / "sub").mkdir()
    np.savez(tmp_path / "a.npz", **_ALL)
    os.symlink(tmp_path / "a.npz", tmp_path / "sub" / "a.npz")
    (tmp_path / "sub" / "p.toml").write_text(_HEAD)
    with pytest.raises(ProblemError, match="must lie in the problem's folder"):
        load_problem(tmp_path / "sub" / "p.toml")


def test_a_damaged_arrays_file_is_named(tmp_path):
    np.savez(tmp_path / "a.npz", **_ALL)
    data = (tmp_path / "a.npz").read_bytes()
    (tmp_path / "a.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "p.toml").write_text(_HEAD)
    with pytest.raises(ProblemError, match="a.npz: not a readable .npz archive"):
        load_problem(tmp_path / "p.toml")


def _modules_after(code):
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint('\\n'.join(sorted(sys.modules)))"],
                         cwd=ROOT, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
                         check=True).stdout.split()
    return set(out)


def test_steer_on_a_missing_file_loads_no_numerical_library(tmp_path):
    mods = _modules_after("from ecogsteer.cli import main\n"
                          f"assert main(['steer', {str(tmp_path / 'no.toml')!r}, '--out', {str(tmp_path / 'o')!r}]) == 2")
    assert not {m.split(".")[0] for m in mods} & {"numpy", "scipy", "numba"}


def test_a_min_energy_steer_loads_neither_the_qp_nor_sparse_matrices(tmp_path):
    write_problem(tmp_path / "p.toml", _problem(INLINE_CHANNELS + 1, T=300), arrays=True)
    mods = _modules_after("from ecogsteer.cli import main\n"
                          f"assert main(['steer', {str(tmp_path / 'p.toml')!r}, '--out', {str(tmp_path / 'o')!r}]) == 0")
    assert "ecogsteer.core.verify" in mods and "ecogsteer.core.design" in mods  # it did run
    # (SciPy's dense linalg is loaded anyway: Numba's CPU target imports scipy.linalg.cython_blas)
    loaded = sorted(m for m in mods if m.startswith(("scipy.sparse", "clarabel", "ecogsteer.core.qp")))
    assert not loaded, f"ecogsteer steer (min-energy) imported {loaded[:5]}"

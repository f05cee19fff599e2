"""bbhec.conventions: the four pose readings, scored by quick seeded solves; inspect --conventions.

Synthetic files are written in each wrong reading (poses inverted, setup flipped, both) and
the check must name the reading that fits; a correct file, noisy or not, must never warn.
Small problems (5 motions of 30 points): each quick solve takes about 0.1 s.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import bbhec
from bbhec import conventions
from bbhec.conventions import convention_warning, score_readings
from bbhec.geometry import inv_T
from bbhec.io import load_corr, save_corr
from bbhec.synth import make_arrays


@pytest.fixture(autouse=True)
def _needs_core(core):
    return core


def _arrays(seed=3, setup="eye-in-hand", noise_px=0.5, **kw):
    return make_arrays(seed=seed, motions=5, points=30, noise_px=noise_px, setup=setup, **kw)


def _file(tmp_path, name, arrays, invert=False, setup=None):
    """Write ``arrays`` as a corr.npz, with the poses inverted and/or the setup replaced."""
    a = dict(arrays)
    if invert:
        a["T_base_gripper"] = inv_T(a["T_base_gripper"])
    if setup is not None:
        a["setup"] = np.array(setup)
    path = tmp_path / name
    save_corr(path, **a)
    return path


# (true setup, invert the poses in the file, setup written in the file) -> the wrong readings
WRONG = [
    ("eye-in-hand", True, None),            # base->gripper poses, eye-in-hand
    ("eye-in-hand", False, "eye-to-hand"),  # declared eye-to-hand, really eye-in-hand
    ("eye-to-hand", False, "eye-in-hand"),  # declared eye-in-hand, really eye-to-hand
    ("eye-to-hand", True, None),            # base->gripper poses, eye-to-hand
]


@pytest.mark.parametrize("true_setup,invert,declared", WRONG,
                         ids=["inverted-eih", "eth-declared-for-eih", "eih-declared-for-eth",
                              "inverted-eth"])
def test_wrong_reading_is_detected_and_named(tmp_path, true_setup, invert, declared):
    path = _file(tmp_path, "wrong.npz", _arrays(setup=true_setup), invert=invert, setup=declared)
    problem = load_corr(path)
    rep = score_readings(problem)
    assert rep.verdict == "other", rep.summary()
    # The reading that fits is one of the two of the other problem; the true one among them.
    true_label = f"poses {'inverted' if invert else 'as given'}, {true_setup}"
    fitting = {r.label for r in rep.readings if r.problem == 1}
    assert true_label in fitting
    assert not rep.best.declared and rep.best.problem == 1
    d, o = rep.declared.error_deg, rep.best.error_deg
    assert o < 0.2 < 2.0 < d  # 0.5 px noise fits at ~0.05°; the wrong reading at degrees
    w = rep.warning
    assert w is not None and "\n" not in w
    assert f"'poses inverted, {problem.setup}'" in w  # the reading that fits, named
    assert f"{o:.3g}°" in w and f"{d:.3g}°" in w      # both errors
    assert f"declared 'poses as given, {problem.setup}'" in w
    # convention_warning from the declared E gives the same verdict.
    w2 = convention_warning(problem, math.radians(d))
    assert w2 is not None and f"'poses inverted, {problem.setup}'" in w2 and f"{d:.3g}°" in w2


@pytest.mark.parametrize("setup,noise_px", [("eye-in-hand", 0.0), ("eye-in-hand", 2.0),
                                            ("eye-to-hand", 0.5)])
def test_correct_file_never_warns(tmp_path, setup, noise_px):
    problem = load_corr(_file(tmp_path, "ok.npz", _arrays(seed=5, setup=setup, noise_px=noise_px)))
    rep = score_readings(problem)
    assert rep.verdict == "declared" and rep.warning is None, rep.summary()
    assert rep.best.problem == 0 and rep.readings[0].declared
    assert convention_warning(problem, math.radians(rep.declared.error_deg)) is None


def test_indistinguishable_readings_share_one_solve(tmp_path):
    """Poses inverted and setup flipped together give the declared motions: not detectable
    (and not wrong as far as the images go); each problem is solved once."""
    a = _arrays(seed=4)
    problem = load_corr(_file(tmp_path, "both.npz", a, invert=True, setup="eye-to-hand"))
    assert np.allclose(problem.R_B, load_corr(_file(tmp_path, "a.npz", a)).R_B)
    rep = score_readings(problem)
    assert rep.verdict == "declared" and rep.warning is None
    r = rep.readings
    assert [x.problem for x in r] == [0, 0, 1, 1]
    assert r[0].error_deg == r[1].error_deg and r[2].error_deg == r[3].error_deg
    assert rep.indistinguishable == (("poses as given, eye-to-hand", "poses inverted, eye-in-hand"),
                                     ("poses inverted, eye-to-hand", "poses as given, eye-in-hand"))
    text = rep.summary()
    assert "images alone cannot tell 'poses as given, eye-to-hand' from 'poses inverted, eye-in-hand'" in text
    d = rep.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["verdict"] == "declared" and d["declared"] == "poses as given, eye-to-hand"
    assert len(d["readings"]) == 4 and d["rule"] == {"ratio": 0.5, "min_declared_deg": 0.1}


def test_small_declared_error_warns_without_solving(monkeypatch):
    problem = bbhec.synth.make_problem(seed=1, motions=4, points=10)

    def boom(*a, **k):
        raise AssertionError("no solve expected")

    monkeypatch.setattr(conventions, "_quick_solve", boom)
    assert convention_warning(problem, math.radians(0.09)) is None
    assert convention_warning(problem, float("nan")) is None


def test_gross_outliers_are_inconclusive_not_a_warning():
    """With 20% gross outliers both L-inf fits are dominated by them (measured: within 10-25%
    of each other, either way round): the rule stays silent."""
    problem = bbhec.synth.make_problem(seed=0, motions=5, points=30, noise_px=1.0, outliers=0.2)
    rep = score_readings(problem)
    assert rep.verdict == "inconclusive" and rep.warning is None, rep.summary()
    assert "inconclusive" in rep.summary()


def test_cli_inspect_conventions_table(cli, tmp_path):
    ok = _file(tmp_path, "ok.npz", _arrays(seed=5))
    code, out, err = cli("inspect", "--conventions", ok)
    assert code == 0, err
    assert "no warnings" in out  # the usual output first
    table = out[out.index("conventions ("):]
    for label in ("poses as given, eye-in-hand", "poses inverted, eye-to-hand",
                  "poses inverted, eye-in-hand", "poses as given, eye-to-hand"):
        assert label in table
    assert "declared, best" in table and "verdict: the declared reading fits clearly best" in table
    assert "warning" not in table

    bad = _file(tmp_path, "bad.npz", _arrays(seed=5), invert=True)
    code, out, err = cli("inspect", "--conventions", bad)
    assert code == 0, err
    warn = [l for l in out.splitlines() if "warning: pose convention" in l]
    assert len(warn) == 1 and "'poses inverted, eye-in-hand'" in warn[0], out

    code, out, _ = cli("inspect", ok)  # without the flag: no table, no solve
    assert "conventions (" not in out
    code, _, err = cli("inspect", "--conventions", "--threads", "-1", ok)
    assert code == 2 and "--threads" in err


def test_cli_inspect_conventions_not_clearly_better(cli, tmp_path):
    """The outlier case above: the other reading has the smaller E (by 7%), not clearly: a
    warning line says so, the verdict stays inconclusive."""
    p = tmp_path / "o.npz"
    save_corr(p, **make_arrays(seed=0, motions=5, points=30, noise_px=1.0, outliers=0.2))
    code, out, err = cli("inspect", "--conventions", "--no-uncertainty", p)
    assert code == 0, err
    assert "verdict: inconclusive" in out
    warn = [l for l in out.splitlines() if "warning:" in l]
    assert len(warn) == 1 and "fits slightly better" in warn[0] and "not clearly" in warn[0], out

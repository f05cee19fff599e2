"""``bbhec report``, the trajectory it plots, the notebook views and the example notebook.

One fast solve of the sample (rel_tol 0.3, about 2 s) serves every test; the browser test is in
``test_report_browser.py``.
"""
from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import IN_CI, REPO

SAMPLE = REPO / "data" / "sample.npz"
FAST = {"rel_tol": 0.3, "time_limit_s": 20}


def _need(module: str):
    """Import ``module`` (a test dependency of the [test] extra); skip without it, fail in CI."""
    try:
        return __import__(module)
    except ImportError as exc:
        if IN_CI:
            pytest.fail(f"{module} is not installed (CI=true: required): {exc}", pytrace=False)
        pytest.skip(f"{module} is not installed: pip install '.[test]'")


@pytest.fixture(scope="module")
def solved(tmp_path_factory, core):
    """(problem, solution, result.json path) of a fast solve of the sample."""
    import bbhec

    _need("matplotlib")
    problem = bbhec.load_corr(SAMPLE)
    sol = bbhec.solve(problem, FAST)
    path = tmp_path_factory.mktemp("report") / "sample.result.json"
    sol.save_json(path)
    return problem, sol, path


def _imgs(text: str) -> list[str]:
    return re.findall(r'<img[^>]*src="([^"]*)"', text)


# -- the trajectory ------------------------------------------------------------------------------
def test_trajectory_is_recorded_in_stats(solved):
    _, sol, path = solved
    tr = json.loads(path.read_text())["stats"]["trajectory"]
    n = len(tr["t_s"])
    assert n >= 2 and all(len(tr[k]) == n for k in ("upper_bound_deg", "lower_bound_deg", "search"))
    t = np.array(tr["t_s"])
    assert np.all(np.diff(t) >= 0) and t[0] >= 0
    L, U, s = (np.array(tr[k], float) for k in ("lower_bound_deg", "upper_bound_deg", "search"))
    for k in np.unique(s):  # L never falls within one search, and stays below U
        assert np.all(np.diff(L[s == k]) >= -1e-12)
    assert np.all(L <= U + 1e-12)
    # The last point is the final search's answer: its certified bound.
    assert L[-1] == pytest.approx(sol.lower_bound_deg, abs=1e-9)
    assert "trajectory" not in sol.stats  # Solution.stats stays scalars (bbhec solve -v prints it)


def test_trajectory_thins_and_keeps_search_ends():
    from bbhec.progress import Trajectory

    seen = []
    tr = Trajectory(seen.append, max_points=20)
    for k in range(3):
        tr.new_search()
        for i in range(50):
            tr({"upper_bound": 1.0, "lower_bound": i / 100, "elapsed_s": i})
    tr({"message": "outlier round 1"})
    d = tr.to_dict()
    assert len(seen) == 151  # every update passed on
    assert len(d["t_s"]) <= 40 and d["events"][0][1] == "outlier round 1"
    s = np.array(d["search"])
    assert set(s) == {0, 1, 2}
    L = np.array(d["lower_bound_deg"])
    for k in range(3):  # first and last point of every search survive the thinning
        assert L[s == k][0] == pytest.approx(0.0) and L[s == k][-1] == pytest.approx(np.degrees(0.49))


def test_residual_direction_reaches_the_epipolar_plane(solved):
    """Turning ray i by asin|b.n| along the drawn direction puts it on its epipolar plane."""
    from bbhec.geometry import R_from_rotvec
    from bbhec.report.figures import image_residuals

    problem, sol, _ = solved
    d = image_residuals(problem.rays1, problem.rays2, problem.pair_index, problem.R_B,
                        problem.t_B, sol.X)
    R, t = sol.X[:3, :3], sol.X[:3, 3]
    for n_ in range(0, problem.n_corr, 17):
        k = problem.pair_index[n_]
        x, y = problem.rays1[n_], problem.rays2[n_]
        RB, tB = problem.R_B[k], problem.t_B[k]
        normal = np.cross((RB - np.eye(3)) @ t + tB, RB @ R @ y)
        normal /= np.linalg.norm(normal)
        s = float(np.dot(R @ x, normal))
        axis = np.cross(x, d[n_])
        turned = R_from_rotvec(np.arcsin(abs(s)) * axis / np.linalg.norm(axis)) @ x
        assert abs(np.dot(R @ turned, normal)) < 1e-9 + 1e-6 * abs(s)


# -- the page ------------------------------------------------------------------------------------
def test_report_with_corr_and_compare(solved, cli, tmp_path):
    _, sol, path = solved
    code, out, err = cli("compare", "--corr", SAMPLE, "--no-solve", "--json", "-q")
    assert code == 0
    cmp = tmp_path / "compare.json"
    cmp.write_text(out)
    html = tmp_path / "report.html"
    code, out, err = cli("report", path, "--corr", SAMPLE, "--compare", cmp, "--out", html)
    assert code == 0, err
    text = html.read_text(encoding="utf-8")
    imgs = _imgs(text)
    # bounds, box plots, histogram, image residuals, frames, uncertainty
    assert len(imgs) == 6 and all(s.startswith("data:image/png;base64,") for s in imgs)
    for h in ("Upper and lower bound against time", "Errors", "Residuals on the image plane",
              "Frames", "Uncertainty of X", "Compared with other methods", "X_true"):
        assert h in text
    # Self-contained: no script, no external resource.
    assert "<script" not in text.lower()
    assert not re.search(r'(src|href)="(?!data:)', text)
    assert not re.search(r"url\(", text)
    assert f"{sol.error_deg:.6g}" in text
    assert "Calibration board" not in text  # no board block: no section (tests in _board.py)


def test_report_without_corr(solved, cli, tmp_path):
    _, _, path = solved
    html = tmp_path / "r.html"
    code, out, err = cli("report", path, "--out", html, "-q")
    assert code == 0 and err == ""
    text = html.read_text(encoding="utf-8")
    assert len(_imgs(text)) == 4  # bounds, per-motion bars, frames, uncertainty
    assert "no --corr" in text
    assert "Calibration board" not in text


def _one_line_exit_3(cli, out_path, *argv):
    code, out, err = cli(*argv, "--out", out_path)
    assert code == 3, (code, err)
    assert err.count("\n") == 1 and err.startswith("bbhec: error: "), err
    assert not out_path.exists()
    assert not list(out_path.parent.glob(".*tmp*"))  # no temporary file left either
    return err


def test_bad_input_exits_3_and_writes_nothing(solved, cli, tmp_path):
    _, _, path = solved
    out = tmp_path / "out" / "report.html"
    out.parent.mkdir()
    other_tool = tmp_path / "calibration.json"  # e.g. another tool's hand-eye result
    other_tool.write_text(json.dumps({"format": "easy_handeye", "transformation": {
        "x": 0, "y": 0, "z": 0, "qx": 0, "qy": 0, "qz": 0, "qw": 1}}))
    err = _one_line_exit_3(cli, out, "report", other_tool)
    assert "not a bbhec result.json" in err
    not_json = tmp_path / "x.json"
    not_json.write_text("[1, 2")
    _one_line_exit_3(cli, out, "report", not_json)

    import bbhec.synth

    corr2 = tmp_path / "other.npz"
    bbhec.synth.write_corr(corr2, seed=3, motions=6, points=30)
    err = _one_line_exit_3(cli, out, "report", path, "--corr", corr2)
    assert "sha256" in err and "does not match" in err

    cmp = tmp_path / "cmp.json"
    cmp.write_text(json.dumps({"input": {"sha256": "0" * 64}, "methods": [{"name": "m"}]}))
    err = _one_line_exit_3(cli, out, "report", path, "--compare", cmp)
    assert "another input" in err
    cmp.write_text(json.dumps({"rows": []}))
    _one_line_exit_3(cli, out, "report", path, "--compare", cmp)


def test_report_usage_errors(solved, cli, tmp_path):
    _, _, path = solved
    code, _, err = cli("report", path)  # --out is required
    assert code == 2
    code, _, err = cli("report", path, "--out", tmp_path / "missing" / "r.html")
    assert code == 2 and "does not exist" in err


# -- notebook views ------------------------------------------------------------------------------
def test_repr_html(solved):
    import bbhec

    problem, sol, _ = solved
    ev = bbhec.evaluate(problem, sol.X)
    for obj, words in ((problem, ("views / motions / correspondences", "eye-in-hand")),
                       (sol, ("certified lower bound", sol.status)),
                       (ev, ("max angular error E(X)", "support"))):
        text = obj._repr_html_()
        assert "<table" in text and len(_imgs(text)) == 1
        for w in words:
            assert w in text


def test_example_notebook_runs(core, tmp_path):
    """examples/calibrate_sample.ipynb runs top to bottom (nbclient) on data/sample.npz."""
    nbformat = _need("nbformat")
    nbclient = _need("nbclient")
    _need("ipykernel")
    _need("matplotlib")
    src = REPO / "examples" / "calibrate_sample.ipynb"
    nb = nbformat.read(src, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                                     resources={"metadata": {"path": str(src.parent)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    html = [o for o in outputs if "text/html" in o.get("data", {})]
    assert len(html) >= 3  # the problem, the solution, an evaluation
    assert any("image/png" in o.get("data", {}) for o in outputs)
    assert any("6 figures" in o.get("text", "") for o in outputs if o.output_type == "stream")

"""The report's "Calibration board" section (a result with a ``board`` block).

One board solve serves every test here and the browser test (``board_result``, cached for the
session): a synthetic 12-view board (0.3 px corners, robot noise 0.05° / 0.5 mm) whose view 3
robot pose is turned 5°, so the target-based solve leaves it out as a robot-pose outlier.
"""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from test_report import _imgs, _need

OUTLIER_VIEW = 3
_CACHE: dict = {}


def board_result(tmp_path_factory):
    """(result.json path, corr.npz path) of the board solve (made once per session)."""
    if "paths" not in _CACHE:
        pytest.importorskip("cv2", reason="the target-based solve needs OpenCV for PnP")
        _need("matplotlib")
        import bbhec
        from bbhec.board import from_views, synthetic_views
        from bbhec.geometry import R_from_rotvec

        v = synthetic_views(seed=0, views=12, noise_px=0.3, pose_noise_deg=0.05,
                            pose_noise_m=0.0005)
        T = v["robot_poses_T_base_gripper"]
        T[OUTLIER_VIEW, :3, :3] = T[OUTLIER_VIEW, :3, :3] @ R_from_rotvec(np.radians([5.0, 0, 0]))
        d = tmp_path_factory.mktemp("board_report")
        corr, res = d / "board.npz", d / "board.result.json"
        np.savez(corr, **from_views(v))
        bbhec.solve(corr, bbhec.Options(rel_tol=0.3, time_limit_s=3)).save_json(res)
        _CACHE["paths"] = (res, corr)
    return _CACHE["paths"]


@pytest.fixture(scope="module")
def board(tmp_path_factory, core):
    res, corr = board_result(tmp_path_factory)
    result = json.loads(res.read_text())
    assert [o["view"] for o in result["board"]["robot_pose_outliers"]] == [OUTLIER_VIEW]
    return res, corr, result


def _section(text: str) -> str:
    """The page from the board heading to the next h2."""
    m = re.search(r"<h2>Calibration board</h2>(.*?)<h2>", text, re.S)
    assert m, "no Calibration board section"
    return m.group(1)


def test_board_section_and_its_numbers(board, cli, tmp_path):
    from bbhec.baselines.scoring import truth_errors
    from bbhec.report.html import esc, fmt

    res, corr, result = board
    html = tmp_path / "board.html"
    code, _, err = cli("report", res, "--corr", corr, "--out", html, "-q")
    assert code == 0, err
    text = html.read_text(encoding="utf-8")
    assert len(_imgs(text)) == 7  # the six of a --corr page and the per-view reprojection
    sec = _section(text)
    b = result["board"]
    assert len(_imgs(sec)) == 1 and 'alt="board reprojection per view"' in sec
    # The board X beside the certified L-inf X, and how far apart they are.
    rot, dist = truth_errors(np.array(result["linf"]["X"]), np.array(b["X"]))
    row = re.search(r"<td>certified L∞ \(2D-2D\)</td>(.*?)</tr>", sec, re.S)
    assert row and f"<td>{fmt(rot, 3)}</td>" in row.group(1) and f"<td>{fmt(dist, 3)}</td>" \
        in row.group(1), sec[:2000]
    assert f"{b['translation'][0]:.6g}" in sec
    # Reprojection, noise, certificate, intrinsics decision, 1-sigma.
    assert f"{fmt(b['reprojection_rms_px'], 3)} / {fmt(b['reprojection_max_px'], 3)} px" in sec
    n = b["noise"]
    for v in (n["pixel"], n["robot_rotation_deg"], n["robot_translation"]):
        assert fmt(v, 3) in sec
    rel = b["relaxation"]
    assert f"relative gap {rel['relative_gap']:.1e}, eigenvalue ratio " \
           f"{rel['eigenvalue_ratio']:.1e}" in sec
    t = b["intrinsics_test"]
    assert f"{fmt(t['likelihood_ratio'], 4)} (threshold {fmt(t['threshold'], 4)})" in sec
    sc = b["scale"]
    assert (f"board scale (from the robot's translations)</th><td>{sc['estimate']:.5f} ± "
            f"{fmt(sc['sigma'], 2)} of the given size ({esc(sc['action'])}") in sec, sec[:3000]
    assert "kept as given" in sec and "refined K" not in sec
    u = b["uncertainty"]
    assert ", ".join(f"{fmt(s, 3)}°" for s in u["rotation_deg"]) in sec
    assert ", ".join(fmt(s, 3) for s in u["translation"]) in sec
    # The rejected pose is named with its errors.
    o = b["robot_pose_outliers"][0]
    assert "robot-pose outliers</h3>" in sec
    assert (f'<td class="num">{OUTLIER_VIEW}</td><td class="num">{fmt(o["rotation_deg"])}</td>'
            f'<td class="num">{fmt(o["translation"])}</td>') in sec
    assert "from the recorded robot pose" in sec


def test_board_section_without_corr(board, cli, tmp_path):
    res, _, _ = board
    html = tmp_path / "board.html"
    code, _, err = cli("report", res, "--out", html, "-q")
    assert code == 0, err
    text = html.read_text(encoding="utf-8")
    assert len(_imgs(text)) == 5  # bounds, per-motion bars, board per view, frames, uncertainty
    sec = _section(text)
    assert "give --corr for their RMS" in sec and f'<td class="num">{OUTLIER_VIEW}</td>' in sec


def test_per_view_figure_marks_the_outliers():
    """Outliers: a bar at a known RMS (cut at the axis' top when far above the kept views), a
    mark on the axis when unknown; their errors are written on the figure."""
    _need("matplotlib")
    from bbhec.report.figures import per_view_reprojection

    kept = [[0, 0.4], [1, 0.5], [3, 0.3]]
    outl = [{"view": 2, "rotation_deg": 4.7, "translation": 0.02}]
    fig = per_view_reprojection(kept, outl, {2: 30.0}, 0.41, "px", "m")
    ax = fig.axes[0]
    texts = [t.get_text() for t in ax.texts]
    assert texts == ["30 px\n4.7°\n0.02 m"]
    assert ax.get_ylim()[1] < 30.0 and [t.get_text() for t in ax.get_xticklabels()] == \
        ["0", "1", "2", "3"]
    fig = per_view_reprojection(kept, outl, None, 0.41, "px", "m")
    assert [t.get_text() for t in fig.axes[0].texts] == ["4.7°\n0.02 m"]


def test_intrinsics_rows_when_freed():
    from bbhec.report.html import intrinsics_rows

    board = {"intrinsics": "free", "K": [[1080.0, 0, 640.2], [0, 1079.9, 480.1], [0, 0, 1]],
             "intrinsics_test": {"likelihood_ratio": 250.0, "threshold": 18.467, "freed": True,
                                 "cv_cost_difference": -12.5, "cv_cost_standard_error": 2.1,
                                 "cv_relative_difference": -0.41, "cv_standard_error": 0.05,
                                 "cv_views": 12}}
    rows = dict((r[0], r[1]) for r in intrinsics_rows(board, K_given=np.diag([1078.9, 1078.9, 1])))
    assert rows["intrinsics"].startswith("refined")
    assert rows["likelihood ratio"] == "250 (threshold 18.47)"
    assert rows["held-out views (12): predictive cost, free K − given K"] == "-12.5 ± 2.1"
    assert rows["held-out views: pixel error, free K relative to given K"] == "-41 ± 5 %"
    assert rows["freed"] == "yes"
    assert "fx 1080.00, fy 1079.90, cx 640.20, cy 480.10" in rows["refined K"]
    assert "given: fx 1078.90" in rows["refined K"]
    kept = dict((r[0], r[1]) for r in intrinsics_rows(
        {"intrinsics": "fixed", "K": board["K"], "intrinsics_test": {
            "likelihood_ratio": 40.0, "threshold": 18.467, "freed": False,
            "cv_note": "5 views: too few"}}))
    assert "does not predict held-out views better" in kept["intrinsics"]
    assert kept["held-out views"] == "5 views: too few" and "refined K" not in kept


def test_no_board_no_section(core):
    """Without a board block: no section, not even a heading."""
    from bbhec.report import _board_section

    assert _board_section({"X": np.eye(4).tolist()}, None) == []

"""Board input: the board keys of corr.npz (load_corr, Problem), bbhec.board.from_views and
``bbhec board-import`` (synthetic boards and the shared per-view files)."""
from __future__ import annotations

import numpy as np
import pytest

import bbhec
from bbhec import InputError, Problem, load_corr
from bbhec.board import consecutive_pairs, from_views, pair_correspondences, synthetic_views
from bbhec.io import problem_from_mapping, save_corr

VIEW_SETS = ("CS_synthetic_1", "CS_synthetic_2", "CS_synthetic_3", "kuka_1", "koide_calib_a")


@pytest.fixture(scope="module")
def views():
    return synthetic_views(0, views=6, noise_px=0.2)


def board_arrays(views, **kw):
    return from_views(views, **kw)


def write_raw(path, arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


# --------------------------------------------------------------------------------------
# valid input


def test_from_views_synthetic_keys_and_correspondences(views):
    a = board_arrays(views)
    V, P = views["corners_px"].shape[:2]
    assert a["board_points"].shape == (P, 3) and a["board_uv"].shape == (V, P, 2)
    assert np.array_equal(a["pairs"], views["pairs"])
    # Every board point is seen in every view: each consecutive pair has all P in point order.
    assert a["x1"].shape == ((V - 1) * P, 2)
    assert np.array_equal(a["pair_index"], np.repeat(np.arange(V - 1), P))
    assert np.array_equal(a["x1"][:P], views["corners_px"][0])
    assert np.array_equal(a["x2"][:P], views["corners_px"][1])
    assert np.array_equal(a["X_true"], views["X_gt_gripper_cam"])
    assert "K" in a and "dist" in a


def test_board_keys_load_into_problem(tmp_path, views):
    a = board_arrays(views)
    save_corr(tmp_path / "c.npz", **a)
    prob = load_corr(tmp_path / "c.npz")
    assert prob.has_board and prob.input_kind == "pixels"
    assert np.array_equal(prob.board_points, a["board_points"])
    assert np.array_equal(prob.board_uv, a["board_uv"])  # as given: pixels
    assert np.array_equal(prob.board_views, np.arange(6))
    # board_normalised undistorts the pixels: the file's points_norm.
    assert np.allclose(prob.board_normalised(), views["points_norm"], atol=1e-12)
    # to_arrays writes rays without K, so board_uv goes out normalised and reloads the same.
    back = problem_from_mapping(prob.to_arrays())
    assert back.K is None and back.has_board
    assert np.allclose(back.board_uv, views["points_norm"], atol=1e-12)
    # Without board keys nothing changes.
    plain = bbhec.synth.make_problem(seed=1, motions=3, points=5)
    assert not plain.has_board and plain.board_seen is None and plain.board_views.size == 0
    assert "board_uv" not in plain.to_arrays()


def test_nan_marks_unseen_points_and_from_arrays(views):
    a = board_arrays(views, pixels=False)
    uv = a["board_uv"].copy()
    uv[0, :10] = np.nan
    uv[3, :] = np.nan  # a view that does not see the board at all
    keys = ("T_base_gripper", "pairs", "x1", "x2", "pair_index")
    prob = Problem.from_arrays(**{k: a[k] for k in keys}, board_points=a["board_points"],
                               board_uv=uv)
    assert prob.input_kind == "normalised"
    assert np.array_equal(prob.board_views, [0, 1, 2, 4, 5])
    assert prob.board_seen[0].sum() == a["board_points"].shape[0] - 10
    assert np.isnan(prob.board_normalised()[3]).all()


def test_pair_correspondences_use_common_points_only():
    uv = np.arange(3 * 5 * 2, dtype=float).reshape(3, 5, 2)
    uv[0, 1] = np.nan
    uv[1, 3] = np.nan
    uv[2] = np.nan
    pairs, x1, x2, idx, dropped = pair_correspondences(uv, [(0, 1), (1, 2)])
    assert pairs.tolist() == [[0, 1]] and dropped == [(1, 2)]
    assert np.array_equal(x1, uv[0, [0, 2, 4]]) and np.array_equal(x2, uv[1, [0, 2, 4]])
    assert idx.tolist() == [0, 0, 0]
    uv[2, :4] = 1.0  # view 2 sees 4 points: consecutive pairs skip nothing
    assert consecutive_pairs(uv).tolist() == [[0, 1], [1, 2]]


def test_from_views_invalid_views_and_consecutive_pairs(views):
    v = dict(views)
    v["valid"] = np.array([True, True, False, True, True, True])
    del v["pairs"]
    a = from_views(v)
    assert np.isnan(a["board_uv"][2]).all()
    assert a["pairs"].tolist() == [[0, 1], [1, 3], [3, 4], [4, 5]]


def test_from_views_missing_keys(views):
    v = dict(views)
    del v["corners_px"]
    with pytest.raises(InputError, match="'corners_px'"):
        from_views(v)
    a = from_views(v, pixels=False)  # points_norm is still there
    assert "K" not in a
    v = dict(views)
    del v["robot_poses_T_base_gripper"]
    with pytest.raises(InputError, match="'robot_poses_T_base_gripper'"):
        from_views(v)


# --------------------------------------------------------------------------------------
# bad input: one InputError (exit 3, one line) naming the key


def _bad_cases(a):
    P = a["board_points"].shape[0]
    cases = {}
    b = dict(a)
    b["board_uv"] = a["board_uv"][:, : P - 3]
    cases["uv_shape"] = (b, "board_uv", "must have shape")
    b = dict(a)
    b["board_uv"] = a["board_uv"][:-1]
    cases["uv_views"] = (b, "board_uv", "must have shape")
    b = dict(a)
    b["board_points"] = a["board_points"][:3]
    b["board_uv"] = a["board_uv"][:, :3]
    cases["few_points"] = (b, "board_points", "at least 4")
    b = dict(a)
    uv = a["board_uv"].copy()
    uv[2:, 3:] = np.nan  # views 2.. see 3 points only: 2 views see the board
    b["board_uv"] = uv
    cases["few_views"] = (b, "board_uv", "only 2 view(s) see the board")
    b = dict(a)
    pts = a["board_points"].copy()
    pts[4, 1] = np.inf
    b["board_points"] = pts
    cases["nonfinite_points"] = (b, "board_points", "non-finite")
    b = dict(a)
    pts = a["board_points"].copy()
    pts[:, 1] = 0.0
    b["board_points"] = pts
    cases["collinear"] = (b, "board_points", "one line")
    b = dict(a)
    uv = a["board_uv"].copy()
    uv[1, 2, 0] = np.nan
    b["board_uv"] = uv
    cases["half_nan"] = (b, "board_uv", "one NaN coordinate")
    b = dict(a)
    uv = a["board_uv"].copy()
    uv[1, 2] = np.inf
    b["board_uv"] = uv
    cases["inf_uv"] = (b, "board_uv", "infinite")
    b = dict(a)
    del b["board_points"]
    cases["uv_alone"] = (b, "board_points", "is missing")
    b = dict(a)
    del b["board_uv"]
    cases["points_alone"] = (b, "board_uv", "is missing")
    b = dict(a)
    b["board_uv"] = a["board_uv"].astype(str)
    cases["uv_dtype"] = (b, "board_uv", "numeric")
    return cases


@pytest.mark.parametrize("case", ["uv_shape", "uv_views", "few_points", "few_views",
                                  "nonfinite_points", "collinear", "half_nan", "inf_uv",
                                  "uv_alone", "points_alone", "uv_dtype"])
def test_bad_board_input(tmp_path, views, case):
    arrays, key, text = _bad_cases(board_arrays(views))[case]
    p = write_raw(tmp_path / "bad.npz", arrays)
    with pytest.raises(InputError) as info:
        load_corr(p)
    assert info.value.key == key and text in str(info.value)
    assert f"'{key}'" in str(info.value)


@pytest.mark.parametrize("case", ["uv_shape", "few_points", "few_views", "nonfinite_points"])
def test_bad_board_input_exit_3_one_line(tmp_path, views, cli, case):
    arrays, key, _ = _bad_cases(board_arrays(views))[case]
    p = write_raw(tmp_path / "bad.npz", arrays)
    code, out, err = cli("inspect", p)
    assert code == 3 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bbhec: error:") and f"'{key}'" in lines[0]


# --------------------------------------------------------------------------------------
# the command


def test_board_import_cli(tmp_path, views, cli):
    src = write_raw(tmp_path / "views.npz", views)
    code, out, err = cli("board-import", src, "--out", tmp_path / "corr.npz")
    assert code == 0, err
    assert "wrote" in out and "board of 48 points" in out
    prob = load_corr(tmp_path / "corr.npz")
    assert prob.has_board and prob.input_kind == "pixels" and prob.X_true is not None
    code, out, err = cli("board-import", src, "--out", tmp_path / "n.npz", "--normalised", "-q")
    assert code == 0 and out == ""
    assert load_corr(tmp_path / "n.npz").input_kind == "normalised"
    code, _, err = cli("board-import", src, "--out", src)
    assert code == 2 and "input file" in err
    bad = dict(views)
    del bad["board_points"]
    code, _, err = cli("board-import", write_raw(tmp_path / "b.npz", bad), "--out",
                       tmp_path / "x.npz")
    assert code == 3 and "'board_points'" in err and not (tmp_path / "x.npz").exists()


# --------------------------------------------------------------------------------------
# the shared per-view files: the converted correspondences are the shared corr files'


@pytest.mark.parametrize("name", VIEW_SETS)
def test_views_convert_to_the_shared_corr(shared_data, core, name):
    src = shared_data / "views" / f"{name}.npz"
    if not src.exists():
        pytest.skip(f"{src} is absent")
    ref = load_corr(shared_data / f"{name}.npz")
    X_ref = ref.extras["X_reference"]
    e_ref = bbhec.evaluate(ref, X_ref).errors_deg
    for pixels in (True, False):
        prob = problem_from_mapping(from_views(src, pixels=pixels), source=str(src))
        assert prob.has_board and np.array_equal(prob.pairs, ref.pairs)
        assert np.array_equal(prob.extras["X_reference"], X_ref)
        e = bbhec.evaluate(prob, X_ref).errors_deg
        # Same pairs, same corner order: the same exact errors (pixels are undistorted by bbhec
        # to within 1e-15 of the file's points_norm).
        assert e.shape == e_ref.shape
        assert np.allclose(e, e_ref, rtol=0, atol=1e-9)
        for stat in (np.max, np.median, lambda d: np.sqrt(np.mean(d * d))):
            assert abs(stat(e) - stat(e_ref)) <= 1e-9
        if ref.X_true is not None:
            assert np.array_equal(prob.X_true, ref.X_true)

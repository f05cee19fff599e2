"""bbhec match on the real images ../shared/data/images/koide_calib_a (read in place, never copied).

* board mode: the corners agree with the per-view corners of ../shared/data/views/koide_calib_a.npz
  (within 1 px), except where that file's corners are themselves off the board's homography;
* natural-feature mode: R_cam_rel and the epipolar geometry agree with X_reference, the file
  carries the documented inlier threshold, pair 7-8 (whose camera rotation is 2.5° off the
  robot's through the hand-eye rotation) is skipped and listed, and (with the extension built)
  few matches exceed the threshold at X_reference and match + solve (file threshold, default
  refinement) gives an X within 1.0 deg and 10 mm of X_reference (issue 9; measured 0.50 deg,
  8.3 mm with the tracks-view-noise refinement that auto keeps there, 0.97 deg / 7.9 mm with
  the plain one).

Skipped with a reason when the data or OpenCV are absent; failures when CI=true.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

IN_CI = os.environ.get("CI", "").strip().lower() == "true"


def _missing(reason):
    if IN_CI:
        pytest.fail(f"{reason} (CI=true: required)", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="module")
def koide(shared_data):
    try:
        import cv2  # noqa: F401
    except ImportError:
        _missing("OpenCV (opencv-python-headless, extra bbhec[vision]) is not installed")
    d = shared_data / "images" / "koide_calib_a"
    views = shared_data / "views" / "koide_calib_a.npz"
    if not d.is_dir() or not views.is_file():
        _missing(f"{d} or {views} is absent")
    return {"dir": d, "images": str(d), "poses": str(d / "poses.csv"), "camera": str(d / "camera_info.yaml"),
            "X_ref": np.loadtxt(d / "X_reference.txt"), "views": dict(np.load(views, allow_pickle=False))}


def _run(koide, out, *extra):
    from bbhec.cli import main

    code = main(["match", koide["images"], "--poses", koide["poses"], "--camera", koide["camera"],
                 "--out", str(out), "-q", *extra])
    assert code == 0
    return dict(np.load(out, allow_pickle=False))


@pytest.fixture(scope="module")
def board_corr(koide, tmp_path_factory):
    # SQUARE 0.0202 m: the views file's square_size, in the robot's metres (board keys written)
    return _run(koide, tmp_path_factory.mktemp("kb") / "board.npz", "--board", "chessboard:11x9:0.0202")


@pytest.fixture(scope="module")
def sift_corr(koide, tmp_path_factory):
    """Consecutive views (the measurements below are of those pairs), 150 matches a pair."""
    out = tmp_path_factory.mktemp("ks") / "sift.npz"
    return out, _run(koide, out, "--max-matches", "150", "--pairs", "consecutive")


@pytest.fixture(scope="module")
def sift_default(koide, tmp_path_factory):
    """``bbhec match`` with every default (pairs nearest:3)."""
    out = tmp_path_factory.mktemp("kd") / "sift.npz"
    return out, _run(koide, out)


def _homography_residual_px(obj_xy, norm, f):
    import cv2

    H, _ = cv2.findHomography(obj_xy, norm, 0)
    pred = cv2.perspectiveTransform(obj_xy.reshape(-1, 1, 2), H).reshape(-1, 2)
    return np.linalg.norm(pred - norm, axis=1) * f


def test_board_mode_agrees_with_the_views_file(koide, board_corr):
    a, v = board_corr, koide["views"]
    f = float(v["K"][0, 0])
    assert list(a["image_files"]) == list(v["image_files"])
    np.testing.assert_allclose(a["T_base_gripper"], v["robot_poses_T_base_gripper"], atol=1e-9)
    # all 22 views found (the SB detector alone misses 4), all 21 consecutive pairs, 99 corners each
    assert a["pairs"].tolist() == v["pairs"].tolist()
    assert len(a["x1"]) == 21 * 99
    obj = v["board_points"][:, :2]
    # each view's corners (taken from the first pair that contains it)
    # (board mode writes the detected pixels with K/dist; compared undistorted)
    from bbhec.match.verify import normalised

    x1n, x2n = normalised(a, "x1"), normalised(a, "x2")
    per_view = {}
    for m, (i, j) in enumerate(a["pairs"]):
        sel = a["pair_index"] == m
        per_view.setdefault(int(i), (a["corner_id"][sel], x1n[sel]))
        per_view.setdefault(int(j), (a["corner_id"][sel], x2n[sel]))
    assert sorted(per_view) == list(range(22))
    labelling = set()
    defects = {}
    for vv, (ids, x) in per_view.items():
        theirs = v["points_norm"][vv]
        # same corner identity: the nearest of their corners carries our index (one global symmetry)
        dist = np.linalg.norm(x[:, None, :] - theirs[None, :, :], axis=2)
        near = dist.argmin(axis=1)
        labelling.add("same" if np.array_equal(near, ids) else "rot180" if np.array_equal(near, 98 - ids) else "other")
        diff = np.linalg.norm(x - theirs[ids], axis=1) * f
        # Where the two disagree, the views file is the one off the board's homography.
        their_res = _homography_residual_px(obj, theirs, f)
        our_res = _homography_residual_px(obj[ids], x, f)
        assert our_res.max() < 2.0, (vv, our_res.max())
        off = diff > 1.0
        if off.any():
            defects[str(v["image_files"][vv])] = int(off.sum())
            assert np.all(their_res[ids[off]] > 5.0), (vv, their_res[ids[off]])
        assert np.median(diff) < 0.4
    assert labelling == {"same"}
    # The board keys: the views file's board, and its pixels where both have a corner.
    np.testing.assert_allclose(a["board_points"], v["board_points"], atol=1e-12)
    assert a["board_uv"].shape == (22, 99, 2) and np.isfinite(a["board_uv"]).all()
    d_px = np.linalg.norm(a["board_uv"] - v["corners_px"], axis=2)
    print(f"koide board_uv vs the views file's corners_px: median {np.median(d_px):.3f} px, "
          f"{int((d_px > 1).sum())} corners > 1 px")
    assert np.median(d_px) < 0.4 and (d_px > 1).sum() <= 10
    print("views-file corners off the board homography (ours agree with it):", defects)
    assert sum(defects.values()) <= 10  # measured: 002_image.jpg 5 corners, 006_image.jpg 3
    # R_cam_rel (PnP) vs X_reference: conjugate of the robot motion within the rig's noise
    from bbhec.match.verify import rotation_errors_deg

    err = rotation_errors_deg(a, koide["X_ref"])
    assert np.median(err) < 0.6 and err.max() < 3.0, err


def test_natural_features_geometry(koide, sift_corr):
    from bbhec.match.verify import epipolar_px, rotation_errors_deg

    out, a = sift_corr
    assert str(a["match_mode"]) == "sift" and len(a["pairs"]) >= 12
    assert np.bincount(a["pair_index"]).max() <= 150
    err = rotation_errors_deg(a, koide["X_ref"])
    e = epipolar_px(a, koide["X_ref"], 698.3)
    print(f"koide natural features: {len(a['pairs'])} pairs, {len(e)} correspondences, R_cam_rel vs X_ref "
          f"median {np.median(err):.3f} max {err.max():.3f} deg, epipolar px under X_ref median {np.median(e):.2f}")
    assert np.median(err) < 0.6 and err.max() < 2.0, err
    # X_reference is ~0.5 deg / 5 mm from the truth and the robot poses are noisy (README: the
    # board corners' epipolar error under X_reference reaches 27 px), so this is loose.
    assert np.median(e) < 3.0


def test_natural_features_threshold_and_skipped_pairs(koide, sift_corr):
    import json

    from bbhec.match.pipeline import inlier_threshold_deg

    out, a = sift_corr
    f = float(np.mean(np.diag(a["camera_matrix"])[:2]))
    assert float(a["inlier_threshold_deg"]) == pytest.approx(inlier_threshold_deg(2.0, f), rel=1e-12)
    summary = {tuple(s["pair"]): s for s in json.loads(str(a["match_summary"]))}
    assert len(summary) == 21
    rot_skips = {p: s["skipped"] for p, s in summary.items() if s["skipped"] and "rotation" in s["skipped"]}
    print("koide pairs skipped by the rotation checks:", rot_skips)
    # Measured: 7-8 (008/009_image.jpg) is 2.4° off through the hand-eye fit (1.1° in angle); the
    # kept pairs are within 1.3° (16-17; the rest within 0.7°).  Every skip names the tolerance
    # and both angles.
    assert (7, 8) in rot_skips and len(rot_skips) <= 2, rot_skips
    s78 = summary[(7, 8)]
    assert "hand-eye rotation" in rot_skips[(7, 8)] and "> --max-rotation-mismatch 2°" in rot_skips[(7, 8)]
    assert f"(camera {s78['rot_cam_deg']:.2f}°, robot {s78['rot_robot_deg']:.2f}°)" in rot_skips[(7, 8)]
    assert s78["rot_residual_deg"] > 2.0 and abs(s78["rot_robot_deg"] - 31.93) < 0.01
    kept = [s for s in summary.values() if not s["skipped"]]
    assert len(kept) == len(a["pairs"]) >= 12
    assert max(s["rot_residual_deg"] for s in kept) < 1.5


def test_natural_features_errors_at_reference(koide, sift_corr, core):
    import bbhec

    out, a = sift_corr
    e = bbhec.evaluate(bbhec.load_corr(str(out)), koide["X_ref"]).errors_deg
    thr = float(a["inlier_threshold_deg"])
    q50, q95, q99 = np.percentile(e, [50, 95, 99])
    print(f"koide natural features at X_reference: N {len(e)}, median {q50:.3f}, p95 {q95:.3f}, p99 {q99:.3f}, "
          f"max {e.max():.3f} deg; {int((e > thr).sum())} above the threshold {thr:.3f} deg")
    # The genuine matches' errors at X_reference include this rig's robot-pose noise (board corners
    # reach 0.88 deg): the threshold sits above their bulk and flags under 1 %.
    assert q50 < 0.1 and q99 < thr and (e > thr).mean() < 0.01


def test_natural_features_match_then_solve(koide, sift_default, core):
    """Issue 9: natural features, match and solve with their defaults, within 1° / 10 mm of
    X_reference (measured: 0.70° / 7.0 mm, 42 pairs of the 3 nearest views per view)."""
    import json

    import bbhec

    from bbhec.match.verify import rotation_angle_deg

    out, a = sift_default
    assert json.loads(str(a["match_options"]))["pairs"] == "nearest:3"
    sol = bbhec.solve(bbhec.load_corr(str(out)), bbhec.Options(time_limit_s=60))
    X = koide["X_ref"]
    rot = float(rotation_angle_deg(sol.X[:3, :3].T @ X[:3, :3]))
    mm = 1000 * float(np.linalg.norm(sol.X[:3, 3] - X[:3, 3]))
    print(f"koide natural features + solve: status {sol.status}, E {sol.error_deg:.4f} deg, "
          f"LB {sol.lower_bound_deg:.4f} deg; vs X_reference {rot:.3f} deg, {mm:.2f} mm")
    assert rot < 1.0 and mm < 10.0, (rot, mm, sol.status)
    assert sol.refinement.model_choice.chosen == "tracks-view-noise", sol.refinement.model_choice

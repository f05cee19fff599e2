"""bbhec match on scenes the project renders itself (bbhec.match.render), with known X.

Checked against the ground truth: epipolar distances under the true X, R_cam_rel against the
true relative camera rotations, board corners against the projected true corners, and, when the
extension is built, that match + solve recovers X (0.5 deg, 5 mm).
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

IN_CI = os.environ.get("CI", "").strip().lower() == "true"

def need_cv2():
    try:
        import cv2
    except ImportError:
        msg = "OpenCV (opencv-python-headless, extra bbhec[vision]) is not installed"
        if IN_CI:
            pytest.fail(msg + " (CI=true: required)", pytrace=False)
        pytest.skip(msg)
    return cv2


@pytest.fixture(autouse=True, scope="module")
def _opencv():
    need_cv2()


from bbhec.match.board import _grid_perm, detect_board, parse_board_spec
from bbhec.match.verify import epipolar_px, normalised, rotation_angle_deg, rotation_errors_deg

FOCAL = 524.0  # mean focal length of render.default_camera()
ROLLS = [0, 50, 110, 170, 220, 280, 330, 20]  # wide wrist turns: the detector's labelling flips


def _match(cli, d, out, *extra):
    code, stdout, stderr = cli("match", d["images"], "--poses", d["poses"], "--camera", d["camera"], "--out", out, *extra)
    assert code == 0, stderr
    return dict(np.load(out, allow_pickle=False)), stdout, stderr


@pytest.fixture(scope="module")
def texture_set(tmp_path_factory):
    from bbhec.match.render import make_dataset

    return make_dataset(str(tmp_path_factory.mktemp("texture")), kind="texture", n_views=8, seed=0)


@pytest.fixture(scope="module")
def chess_set(tmp_path_factory):
    from bbhec.match.render import make_dataset

    return make_dataset(str(tmp_path_factory.mktemp("chess")), kind="board", board="chessboard:9x7:0.03", rolls=ROLLS)


@pytest.fixture()
def texture_corr(cli, texture_set, tmp_path):
    out = str(tmp_path / "corr.npz")
    arrays, stdout, stderr = _match(cli, texture_set, out)
    return out, arrays, stdout, stderr


def _true_rel(d, pairs):
    """True relative camera rotations (camera-j -> camera-i) from the rendered camera poses."""
    P = d["T_scene_cam"]
    return np.stack([P[i, :3, :3].T @ P[j, :3, :3] for i, j in pairs])


def test_natural_features_file_and_geometry(texture_corr, texture_set):
    out, a, stdout, _ = texture_corr
    assert int(a["format_version"]) == 1 and str(a["setup"]) == "eye-in-hand" and str(a["units"]) == "m"
    assert str(a["match_mode"]) == "sift" and "K" not in a and "dist" not in a
    assert a["pairs"].dtype == np.int64 and a["pair_index"].dtype == np.int64
    # The default pairs (nearest:3): each view with the 3 views nearest to it in robot rotation
    # (every pair matches here), in (i, j) order.
    from bbhec.match.pairs import robot_rotation_deg

    T = texture_set["T_base_gripper"]
    near = set()
    for v in range(8):
        others = sorted((robot_rotation_deg(T, min(u, v), max(u, v)), u) for u in range(8) if u != v)
        near |= {(min(u, v), max(u, v)) for _, u in others[:3]}
    assert a["pairs"].tolist() == [list(p) for p in sorted(near)]
    M = len(near)
    assert 12 <= M <= 24  # 8 views x 3, shared
    N = len(a["pair_index"])
    assert a["x1"].shape == a["x2"].shape == (N, 2)
    counts = np.bincount(a["pair_index"], minlength=M)
    assert counts.min() >= 300 and counts.max() <= 500  # rich texture; capped at --max-matches
    np.testing.assert_allclose(a["T_base_gripper"], texture_set["T_base_gripper"], atol=1e-12)
    # Correspondences: every kept match lies on its epipolar line under the true X (the images
    # carry 1 grey level of noise; RANSAC's threshold is 1 px against the *estimated* E).
    e = epipolar_px(a, texture_set["X"], FOCAL)
    assert np.median(e) < 0.3 and np.percentile(e, 99) < 1.2 and e.max() < 2.5, (np.median(e), e.max())
    # R_cam_rel maps camera-j directions to camera-i (= recoverPose's R transposed).
    # (The nearest pairs of this render include non-consecutive ones, and one of them, 5-7,
    # 26.5° apart with 177 mm of baseline and 500 matches, has its essential matrix 0.33° off;
    # the other 14 are within 0.07°.)
    err = rotation_errors_deg(a, texture_set["X"])
    assert np.median(err) < 0.05 and err.max() < 0.5, err
    np.testing.assert_allclose(a["R_cam_rel"], _true_rel(texture_set, a["pairs"]), atol=1e-2)
    # The transposed convention would be far off (the motions rotate 10 degrees or more).
    wrong = rotation_angle_deg(np.einsum("mij,mjk->mik", a["R_cam_rel"], _true_rel(texture_set, a["pairs"])))
    assert wrong.min() > 10
    # The summary table lists every pair; the file loads with the package's validator.
    assert "pair" in stdout and "inliers" in stdout and f"{M} of {M} pairs kept" in stdout
    import bbhec

    prob = bbhec.load_corr(out)
    assert prob.n_motions == M and prob.n_corr == N and prob.R_cam_rel.shape == (M, 3, 3)
    # The inlier threshold: 4 x --ransac-px (2) / focal, in degrees, a 0-d float read by load_corr.
    thr = a["inlier_threshold_deg"]
    assert thr.shape == () and thr.dtype == np.float64
    assert float(thr) == pytest.approx(np.degrees(4 * 2.0 / FOCAL), rel=1e-12)
    assert prob.inlier_threshold_deg == pytest.approx(float(thr))
    assert f"inlier_threshold_deg {float(thr):.3f}°" in stdout
    # Every pair's rotation agrees with the robot's (rendered, exact poses): nothing skipped.
    summary = json.loads(str(a["match_summary"]))
    res = [s["rot_residual_deg"] for s in summary]
    assert all(r is not None and r < 0.5 for r in res), res
    assert max(abs(s["rot_cam_deg"] - s["rot_robot_deg"]) for s in summary) < 0.5


def test_natural_features_match_then_solve_recovers_X(texture_corr, texture_set, core):
    import bbhec

    out = texture_corr[0]
    sol = bbhec.solve(bbhec.load_corr(out), bbhec.Options(time_limit_s=10, rel_tol=1e-2))
    X = texture_set["X"]
    rot = float(rotation_angle_deg(sol.X[:3, :3].T @ X[:3, :3]))
    trans_mm = 1000 * float(np.linalg.norm(sol.X[:3, 3] - X[:3, 3]))
    print(f"rendered natural features: status {sol.status}, E {sol.error_deg:.4f} deg, "
          f"rotation error {rot:.4f} deg, translation error {trans_mm:.3f} mm")
    assert rot < 0.5 and trans_mm < 5.0, (rot, trans_mm, sol.status)


def test_chessboard_symmetry_resolved_by_robot_motion(cli, chess_set, tmp_path):
    d = chess_set
    spec = parse_board_spec("chessboard:9x7")
    rows, cols = spec.rows, spec.cols
    cam = d["camera_model"]
    perms = {n: _grid_perm(rows, cols, n) for n in ("id", "rot180", "mirror")}
    perms["mirror180"] = perms["mirror"][perms["rot180"]]

    def truth_px(v):
        Tc = np.linalg.inv(d["T_scene_cam"][v])
        Q = d["scene"].board_points @ Tc[:3, :3].T + Tc[:3, 3]
        return Q[:, :2] / Q[:, 2:]

    # The raw detections do NOT share one labelling (else this test would prove nothing): the
    # 9x7 board (10x8 squares) looks the same turned by 180 degrees.
    cv2 = need_cv2()
    raw = []
    for v, name in enumerate(d["names"]):
        gray = cv2.imread(os.path.join(d["images"], name), cv2.IMREAD_GRAYSCALE)
        bv = detect_board(gray, spec, cam)
        assert bv is not None
        t = truth_px(v)
        raw.append(min(perms, key=lambda k: np.abs(t[perms[k]] - bv.norm).max()))
    assert len(set(raw)) == 2, raw

    a, stdout, _ = _match(cli, d, str(tmp_path / "board.npz"), "--board", "chessboard:9x7")
    assert str(a["match_mode"]) == "chessboard:9x7"
    assert "relabelled: rot180" in stdout
    # No SQUARE: no metric size, so no board keys (tests/test_match_board_keys.py has them).
    assert "board_points" not in a and "board_uv" not in a and "gives no SQUARE" in stdout
    assert len(a["pairs"]) == 7 and len(a["x1"]) == 7 * rows * cols
    # After canonicalisation one global labelling fits every view: same index = same corner.
    # Board mode writes the detected pixels with K/dist; compare undistorted.
    assert "K" in a and "dist" in a
    x1n, x2n = normalised(a, "x1"), normalised(a, "x2")
    worst = {k: 0.0 for k in perms}
    for m, (i, j) in enumerate(a["pairs"]):
        sel = a["pair_index"] == m
        ids = a["corner_id"][sel]
        for v, x in ((i, x1n[sel]), (j, x2n[sel])):
            t = truth_px(v)
            for k, p in perms.items():
                worst[k] = max(worst[k], float(np.abs(t[p][ids] - x).max() * FOCAL))
    best = min(worst, key=worst.get)
    assert worst[best] < 1.0 and sorted(worst.values())[1] > 50, worst
    assert epipolar_px(a, d["X"], FOCAL).max() < 0.6
    assert rotation_errors_deg(a, d["X"]).max() < 0.3  # R_cam_rel from the PnP poses
    # Board corners carry identities (no wrong matches to catch): no inlier threshold.
    assert "inlier_threshold_deg" not in a
    assert json.loads(str(a["match_options"]))["max_rotation_mismatch_deg"] == 5.0  # the board default


def test_charuco_corner_ids(cli, tmp_path):
    from bbhec.match.render import make_dataset

    spec = "charuco:7x5:0.045:0.034:DICT_4X4_50"
    d = make_dataset(str(tmp_path / "ch"), kind="board", board=spec, n_views=4, rolls=ROLLS[:4], seed=3)
    a, stdout, _ = _match(cli, d, str(tmp_path / "ch.npz"), "--board", spec, "--min-matches", "12")
    assert len(a["pairs"]) == 3
    x1n, x2n = normalised(a, "x1"), normalised(a, "x2")
    for m, (i, j) in enumerate(a["pairs"]):
        sel = a["pair_index"] == m
        ids = a["corner_id"][sel]
        assert len(ids) >= 12 and len(np.unique(ids)) == len(ids)
        for v, x in ((i, x1n[sel]), (j, x2n[sel])):
            Tc = np.linalg.inv(d["T_scene_cam"][v])
            Q = d["scene"].board_points @ Tc[:3, :3].T + Tc[:3, 3]
            assert np.abs(Q[ids, :2] / Q[ids, 2:] - x).max() * FOCAL < 1.0
    assert rotation_errors_deg(a, d["X"]).max() < 0.3


@pytest.fixture(scope="module")
def e2h_set(tmp_path_factory):
    from bbhec.match.render import make_dataset

    return make_dataset(str(tmp_path_factory.mktemp("e2h")), kind="board", board="chessboard:9x7:0.03", rolls=ROLLS,
                        seed=5, setup="eye-to-hand")


def test_eye_to_hand_board(cli, e2h_set, tmp_path):
    d = e2h_set
    out = str(tmp_path / "e2h.npz")
    a, _, _ = _match(cli, d, out, "--board", "chessboard:9x7", "--setup", "eye-to-hand")
    assert str(a["setup"]) == "eye-to-hand"
    # verify.camera_motions inverts the poses for eye-to-hand, as load_corr does
    assert epipolar_px(a, d["X"], FOCAL).max() < 0.6
    assert rotation_errors_deg(a, d["X"]).max() < 0.3
    np.testing.assert_allclose(a["R_cam_rel"], _true_rel(d, a["pairs"]), atol=6e-3)


def test_eye_to_hand_board_match_then_solve(cli, e2h_set, tmp_path, core):
    import bbhec

    out = str(tmp_path / "e2h.npz")
    _match(cli, e2h_set, out, "--board", "chessboard:9x7", "--setup", "eye-to-hand", "-q")
    sol = bbhec.solve(bbhec.load_corr(out), bbhec.Options(time_limit_s=5, rel_tol=1e-2))
    X = e2h_set["X"]  # T_base_cam
    rot = float(rotation_angle_deg(sol.X[:3, :3].T @ X[:3, :3]))
    mm = 1000 * float(np.linalg.norm(sol.X[:3, 3] - X[:3, 3]))
    print(f"rendered eye-to-hand chessboard: status {sol.status}, E {sol.error_deg:.4f} deg, {rot:.4f} deg, {mm:.3f} mm")
    assert rot < 0.5 and mm < 5.0, (rot, mm)


def test_pose_formats_and_units_round_trip(cli, chess_set, tmp_path):
    from bbhec.geometry import quat_wxyz_from_R

    d = chess_set
    T = d["T_base_gripper"]
    q = np.stack([quat_wxyz_from_R(P[:3, :3]) for P in T])
    p1 = tmp_path / "xyzw.csv"
    p1.write_text("x,y,z,qx,qy,qz,qw\n" + "\n".join(
        ",".join(repr(float(v)) for v in [*P[:3, 3], *qq[1:], qq[0]]) for P, qq in zip(T, q)))
    p2 = tmp_path / "wxyz.json"
    p2.write_text(json.dumps([[*map(float, P[:3, 3]), *map(float, qq)] for P, qq in zip(T, q)]))
    runs = []
    for path, fmt in ((p1, "xyz-qxyzw"), (p2, "xyz-qwxyz")):
        dd = dict(d, poses=str(path))
        a, _, _ = _match(cli, dd, str(tmp_path / f"{fmt}.npz"), "--board", "chessboard:9x7",
                         "--pose-format", fmt, "--units", "mm", "-q")
        runs.append(a)
        assert str(a["units"]) == "mm"
        np.testing.assert_allclose(a["T_base_gripper"], T, atol=1e-9)
    np.testing.assert_array_equal(runs[0]["x1"], runs[1]["x1"])


def test_pairs_all_file_and_skip_reasons(cli, texture_set, tmp_path):
    d = texture_set
    a, stdout, _ = _match(cli, d, str(tmp_path / "all.npz"), "--pairs", "all", "--min-rotation-deg", "20",
                          "--max-matches", "100")
    rows = [ln for ln in stdout.splitlines() if "view_" in ln]
    assert len(rows) == 28  # every i < j of 8 views appears in the summary
    from bbhec.match.pairs import robot_rotation_deg

    T = d["T_base_gripper"]
    small = [(i, j) for i in range(8) for j in range(i + 1, 8) if robot_rotation_deg(T, i, j) < 20]
    assert small  # the flag really removes pairs here
    kept = [tuple(p) for p in a["pairs"].tolist()]
    assert not set(small) & set(kept)
    for i, j in small:
        assert any(r.startswith(f"{i}-{j} ") and "< --min-rotation-deg 20" in r for r in rows)
    # wide-baseline pairs that still match are kept, each capped at 100
    assert np.bincount(a["pair_index"]).max() <= 100
    summary = json.loads(str(a["match_summary"]))
    assert len(summary) == 28 and sum(1 for s in summary if not s["skipped"]) == len(kept)
    # --pairs FILE and --min-matches
    f = tmp_path / "pairs.txt"
    f.write_text("0 2\nview_03.png view_05.png\n1,7\n")
    a2, stdout2, _ = _match(cli, d, str(tmp_path / "file.npz"), "--pairs", str(f), "--min-matches", "400",
                            "--max-matches", "2000")
    summ = {tuple(s["pair"]): s for s in json.loads(str(a2["match_summary"]))}
    assert set(summ) == {(0, 2), (3, 5), (1, 7)}
    for (i, j), s in summ.items():
        if s["skipped"]:
            assert "< --min-matches 400" in s["skipped"] or "rotation" in s["skipped"]
        else:
            assert s["kept"] >= 400
    assert [tuple(p) for p in a2["pairs"].tolist()] == [p for p in [(0, 2), (3, 5), (1, 7)] if not summ[p]["skipped"]]


def _turned_pose_file(d, path, v, deg, about_pair):
    """A copy of the pose file with view ``v``'s gripper rotation turned by ``deg`` about the
    axis of the robot motion ``about_pair`` (so that pair's rotation angle changes by ``deg``)."""
    from bbhec.match.checks import robot_rotations

    T = d["T_base_gripper"].copy()
    R = robot_rotations(T, [about_pair])[0]
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    w *= np.radians(deg) / np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    th = np.linalg.norm(w)
    dR = np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K
    sign = 1 if about_pair[1] == v else -1  # the motion rotates further by deg
    T[v, :3, :3] = T[v, :3, :3] @ (dR if sign > 0 else dR.T)
    path.write_text("\n".join(",".join(repr(float(x)) for x in P.reshape(-1)) for P in T) + "\n")
    return T


def test_pairs_inconsistent_with_the_robot_are_skipped_and_listed(cli, texture_set, tmp_path):
    """A robot pose that is off (here: view 4 turned by 4°) makes the camera rotation of its
    pairs disagree with the robot's: pair 3-4 by 4° in angle, pair 4-5 in angle and/or axis.
    Both are skipped and listed with the reason and both angles; nothing else is dropped."""
    d = texture_set
    poses = tmp_path / "poses_bad.csv"
    T = _turned_pose_file(d, poses, 4, 4.0, (3, 4))
    from bbhec.match.pairs import robot_rotation_deg

    assert abs(robot_rotation_deg(T, 3, 4) - robot_rotation_deg(d["T_base_gripper"], 3, 4) - 4.0) < 1e-6
    a, stdout, _ = _match(cli, dict(d, poses=str(poses)), str(tmp_path / "bad.npz"), "--max-matches", "100",
                          "--pairs", "consecutive")
    assert a["pairs"].tolist() == [[0, 1], [1, 2], [2, 3], [5, 6], [6, 7]]
    rows = {ln.split()[0]: ln for ln in stdout.splitlines() if "view_" in ln}
    assert "skipped: rotation angles differ by 4.0" in rows["3-4"] and "> --max-rotation-mismatch 2°" in rows["3-4"]
    assert "skipped: rotation" in rows["4-5"] and "--max-rotation-mismatch 2°" in rows["4-5"]
    summ = {tuple(s["pair"]): s for s in json.loads(str(a["match_summary"]))}
    for p in ((3, 4), (4, 5)):
        assert f"camera {summ[p]['rot_cam_deg']:.2f}°, robot {summ[p]['rot_robot_deg']:.2f}°" in summ[p]["skipped"]
    assert "5 of 7 pairs kept" in stdout
    # A looser tolerance keeps them (and says so in the file's options).
    a2, stdout2, _ = _match(cli, dict(d, poses=str(poses)), str(tmp_path / "loose.npz"), "--max-matches", "100",
                            "--max-rotation-mismatch", "10", "--pairs", "consecutive")
    assert len(a2["pairs"]) == 7 and json.loads(str(a2["match_options"]))["max_rotation_mismatch_deg"] == 10.0
    # The default pairs (nearest:3): view 4's pairs fail, so the other views try their next
    # nearest; every view but 4 ends with 3 pairs kept, and every pair tried is listed.
    a3, stdout3, _ = _match(cli, dict(d, poses=str(poses)), str(tmp_path / "near.npz"), "--max-matches", "100")
    kept = a3["pairs"].tolist()
    assert json.loads(str(a3["match_options"]))["pairs"] == "nearest:3"
    assert all(4 not in p for p in kept)
    summ3 = json.loads(str(a3["match_summary"]))
    tried4 = [s for s in summ3 if 4 in s["pair"]]
    assert len(tried4) >= 3 and all(s["skipped"].startswith("rotation") for s in tried4), tried4
    for v in set(range(8)) - {4}:
        assert sum(v in p for p in kept) >= 3, (v, kept)
    assert f"{len(kept)} of {len(summ3)} pairs kept" in stdout3
    # View 4 tried every other view (the budget is shared: 12 a view on average) and is named.
    assert len(tried4) == 7
    assert "pairs nearest:3: view 4 (" in stdout3 and "0 kept of 7 tried (every other view tried)" in stdout3


def test_images_paired_with_other_images_poses_are_refused(cli, texture_set, tmp_path):
    """The pose rows shuffled (each image given another image's pose): most pairs rotate by
    another angle than the robot, the few that agree by chance fit no hand-eye rotation, and
    the match is refused (exit 3, naming the key and the question), the table still printed,
    nothing written.  Inverted poses (another convention) pass the angle test and are left to
    ``bbhec solve``'s convention check."""
    d = texture_set
    T = d["T_base_gripper"]
    for name, rows in (("shuffled", T[[3, 6, 0, 7, 1, 5, 2, 4]]), ("inverted", np.linalg.inv(T))):
        poses = tmp_path / f"poses_{name}.csv"
        poses.write_text("\n".join(",".join(repr(float(x)) for x in P.reshape(-1)) for P in rows) + "\n")
        out = tmp_path / f"{name}.npz"
        code, stdout, err = cli("match", d["images"], "--poses", poses, "--camera", d["camera"], "--out", out)
        if name == "shuffled":
            assert code == 3 and not out.exists(), (code, err)
            line = [ln for ln in err.splitlines() if ln.startswith("bbhec")][-1]
            assert "is each image paired with its own pose" in line and "--poses" in line, err
            assert "image pairs rotate by another angle than the robot" in line
            assert "skipped: rotation angles differ" in err  # the table
        else:
            assert code == 0, err
            assert "hand-eye rotation check not applied" in stdout
            assert ("read with --setup eye-to-hand (or every pose inverted), 15 of 15 pairs fit one hand-eye "
                    "rotation") in stdout and "convention check names the reading" in stdout


def test_quaternions_read_in_the_wrong_order_are_refused(cli, texture_set, tmp_path, core):
    """Poses written x y z qx qy qz qw and read as xyz-qwxyz: every rotation angle between views
    survives (the quaternion components are only permuted), so every pair passes the angle test,
    but no hand-eye rotation fits them; read the other way they do (and so, rotation-wise, do
    the inverted poses of the declared reading), a quick solve of each tells them apart, and the
    match is refused naming the --pose-format (exit 3, nothing written).  Read right, it goes
    through; inverted poses read right go through with a note (solve's convention check)."""
    from scipy.spatial.transform import Rotation

    d = texture_set
    rows = [" ".join(repr(float(v)) for v in [*P[:3, 3], *Rotation.from_matrix(P[:3, :3]).as_quat()])
            for P in d["T_base_gripper"]]
    poses = tmp_path / "poses_xyzw.txt"
    poses.write_text("\n".join(rows) + "\n")
    out = tmp_path / "wrong.npz"
    code, _, err = cli("match", d["images"], "--poses", poses, "--pose-format", "xyz-qwxyz", "--camera", d["camera"],
                       "--out", out, "--max-matches", "100")
    assert code == 3 and not out.exists(), err
    line = [ln for ln in err.splitlines() if ln.startswith("bbhec")][-1]
    assert "the poses fit the images when read with --pose-format xyz-qxyzw" in line
    assert "pass --pose-format xyz-qxyzw" in line and "with the poses inverted (or --setup eye-to-hand)" in line
    a, _, _ = _match(cli, dict(d, poses=str(poses)), str(tmp_path / "right.npz"), "--pose-format", "xyz-qxyzw",
                     "--max-matches", "100")
    np.testing.assert_allclose(a["T_base_gripper"], d["T_base_gripper"], atol=1e-9)
    inv = tmp_path / "poses_inverted_xyzw.txt"
    inv.write_text("\n".join(" ".join(repr(float(v)) for v in [*P[:3, 3], *Rotation.from_matrix(P[:3, :3]).as_quat()])
                             for P in np.linalg.inv(d["T_base_gripper"])) + "\n")
    _, stdout, _ = _match(cli, dict(d, poses=str(inv)), str(tmp_path / "inv.npz"), "--pose-format", "xyz-qxyzw",
                          "--max-matches", "100")
    assert "the poses fit as xyz-qxyzw inverted (or with --setup eye-to-hand)" in stdout


def test_axis_error_is_caught_through_the_hand_eye_fit(cli, texture_set, tmp_path):
    """A robot pose turned about an axis that leaves a pair's rotation angle unchanged passes
    the angle test; the rotation-only hand-eye fit over the other pairs catches it."""
    d = texture_set
    T = d["T_base_gripper"].copy()
    from bbhec.match.checks import robot_rotations, rotation_angle_deg as ang

    # Turn view 3 so that the motion 2-3, B = R_2ᵀ R_3, becomes C B Cᵀ, C a 20° turn about an
    # axis orthogonal to B's: the same angle (15°) about an axis 20° away, ∠(B, C B Cᵀ) ≈ 5°.
    R = robot_rotations(T, [(2, 3)])[0]
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.cross(axis, [1.0, 0.0, 0.0])
    n *= np.radians(20.0) / np.linalg.norm(n)
    K = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    th = np.linalg.norm(n)
    C = np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K
    # B' = C B Cᵀ with B = R_2ᵀ R_3: R_3' = R_2 C R_2ᵀ R_3 Cᵀ
    T[3, :3, :3] = T[2, :3, :3] @ C @ R @ C.T
    Bp = robot_rotations(T, [(2, 3)])[0]
    assert abs(ang(Bp) - ang(R)) < 1e-9 and ang(Bp.T @ R) > 4.0
    poses = tmp_path / "poses_axis.csv"
    poses.write_text("\n".join(",".join(repr(float(x)) for x in P.reshape(-1)) for P in T) + "\n")
    a, stdout, _ = _match(cli, dict(d, poses=str(poses)), str(tmp_path / "axis.npz"), "--max-matches", "100",
                          "--pairs", "consecutive")
    rows = {ln.split()[0]: ln for ln in stdout.splitlines() if "view_" in ln}
    assert "from the robot's through the hand-eye rotation fitted to the pairs" in rows["2-3"], rows["2-3"]
    assert [2, 3] not in a["pairs"].tolist() and [0, 1] in a["pairs"].tolist()


def test_progress_lines_and_quiet(cli, texture_set, tmp_path):
    d = texture_set
    code, out, err = cli("match", d["images"], "--poses", d["poses"], "--camera", d["camera"],
                         "--out", str(tmp_path / "a.npz"), "--max-matches", "50", "--pairs", "consecutive")
    assert code == 0
    assert "match: pairs: 7/7" in err and "match: views: 8/8" in err  # plain lines: stderr is no tty
    assert "7 of 7 pairs kept, 350 correspondences" in out
    code, out, err = cli("match", d["images"], "--poses", d["poses"], "--camera", d["camera"],
                         "--out", str(tmp_path / "b.npz"), "--max-matches", "50", "-q")
    assert code == 0 and out == "" and err == ""
    assert os.path.exists(tmp_path / "b.npz")


def test_slipped_corners_are_repaired_or_dropped(chess_set):
    from bbhec.match.board import check_corners

    cv2 = need_cv2()
    d = chess_set
    cam = d["camera_model"]
    spec = parse_board_spec("chessboard:9x7")
    gray = cv2.imread(os.path.join(d["images"], d["names"][0]), cv2.IMREAD_GRAYSCALE)
    bv = detect_board(gray, spec, cam)
    obj = spec.object_points()[:, :2]
    # detect_board's labelling is a grid symmetry of the detector's; refit in its own order
    uv0, norm0 = bv.uv.copy(), bv.norm.copy()
    _, _, valid, fixed = check_corners(gray, uv0, norm0, obj, cam)
    assert valid.all() and fixed == 0  # a clean detection is left alone
    uv = uv0.copy()
    uv[[5, 40]] += [[8.0, -3.0], [-2.0, 9.0]]  # two corners slip onto the next square
    uv[20] = uv0[20] + [60.0, 60.0]  # one far off: refined from the prediction as well
    norm = cam.undistort(uv)
    new_uv, new_norm, valid, fixed = check_corners(gray, uv, norm, obj, cam)
    assert fixed == 3 and valid.all()
    assert np.abs(new_uv - uv0).max() < 0.05
    # a corner whose image content is gone cannot be repaired: it is dropped, not guessed
    blank = gray.copy()
    x, y = np.round(uv0[33]).astype(int)
    blank[y - 12 : y + 13, x - 12 : x + 13] = 128
    uv[33] += [7.0, 7.0]
    _, _, valid, _ = check_corners(blank, uv, cam.undistort(uv), obj, cam)
    assert not valid[33] and valid.sum() == len(valid) - 1

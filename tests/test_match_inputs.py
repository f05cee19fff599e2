"""bbhec match: input readers (poses, camera files, YAML, pairs, image folders) and bad inputs.

Every bad input must fail with exit code 3 and one clear line naming the file/flag and fault.
The CLI cases need OpenCV (``bbhec[vision]``): skipped without it, a failure when CI=true.
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

from bbhec.match import InputError, load_camera, load_poses
from bbhec.match.camera import parse_yaml_subset, read_yaml
from bbhec.match.pairs import select_pairs
from bbhec.match.pipeline import list_images

IN_CI = os.environ.get("CI", "").strip().lower() == "true"


def need_cv2():
    try:
        import cv2  # noqa: F401
    except ImportError:
        msg = "OpenCV (opencv-python-headless, extra bbhec[vision]) is not installed"
        if IN_CI:
            pytest.fail(msg + " (CI=true: required)", pytrace=False)
        pytest.skip(msg)
    return cv2


# ------------------------------------------------------------------------------------------
# Pose files


def _rot_z(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _f(values):
    return [repr(float(v)) for v in values]


def _T(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


POSES = [_T(_rot_z(90), [0.1, 0.2, 0.3]), _T(_rot_z(-30) @ np.diag([1, -1, -1.0]), [-0.5, 0.0, 1.25])]


def _quat_wxyz(R):
    # reference formula for these two rotations (trace > -1), independent of the module under test
    w = np.sqrt(max(0.0, 1 + np.trace(R))) / 2
    if w > 1e-6:
        return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])
    x = np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    return np.array([0.0, x, (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x)])


def test_matrix_csv_with_header_comments_and_separators(tmp_path):
    p = tmp_path / "poses.csv"
    rows = ["# robot poses", "m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33"]
    rows.append(",".join(_f(POSES[0].reshape(-1))))
    rows.append("  ".join(_f(POSES[1].reshape(-1))) + "   # second")
    p.write_text("\n".join(rows) + "\n\n")
    T, notes = load_poses(str(p), "matrix")
    assert T.shape == (2, 4, 4)
    np.testing.assert_allclose(T, np.stack(POSES), atol=1e-15)
    assert notes == []


def test_matrix_json_nested_and_flat(tmp_path):
    p = tmp_path / "poses.json"
    p.write_text(json.dumps({"poses": [POSES[0].tolist(), list(POSES[1].reshape(-1))]}))
    T, _ = load_poses(str(p), "matrix")
    np.testing.assert_allclose(T, np.stack(POSES), atol=1e-15)


def test_quaternion_orders_give_the_same_poses(tmp_path):
    q = [_quat_wxyz(P[:3, :3]) for P in POSES]
    a = tmp_path / "xyzw.csv"
    a.write_text("\n".join(",".join(_f([*P[:3, 3], qq[1], qq[2], qq[3], qq[0]])) for P, qq in zip(POSES, q)))
    b = tmp_path / "wxyz.txt"
    b.write_text("\n".join(" ".join(_f([*P[:3, 3], *qq])) for P, qq in zip(POSES, q)))
    Ta, _ = load_poses(str(a), "xyz-qxyzw")
    Tb, _ = load_poses(str(b), "xyz-qwxyz")
    np.testing.assert_allclose(Ta, np.stack(POSES), atol=1e-12)
    np.testing.assert_allclose(Tb, np.stack(POSES), atol=1e-12)
    # The wrong order on the same file is a different rotation (or an error), never silently equal.
    Tw, _ = load_poses(str(b), "xyz-qxyzw")
    assert np.abs(Tw - Ta).max() > 0.1


def test_slightly_non_orthonormal_matrix_is_projected(tmp_path):
    T = POSES[0].copy()
    T[:3, :3] *= 1 + 2e-5
    p = tmp_path / "p.csv"
    p.write_text(",".join(_f(T.reshape(-1))))
    out, notes = load_poses(str(p), "matrix")
    R = out[0, :3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12
    np.testing.assert_allclose(R, POSES[0][:3, :3], atol=1e-4)
    assert notes and "re-orthonormalised" in notes[0]


@pytest.mark.parametrize(
    "content, fmt, fragment",
    [
        ("1,2,3,0,0,0,1\n", "matrix", "needs 16; rows of 7 numbers are x y z + quaternion: pass --pose-format xyz-qxyzw"),
        ("1,2,3,0,0,0,1\n", "xyz-qzyxw", "unknown quaternion order --pose-format 'xyz-qzyxw'"),
        ("1,2,3,0,0,0,1.2\n", "xyz-qxyzw", "quaternion has norm 1.2, not 1"),
        ("1,2,3,0,0,0\n", "xyz-qwxyz", "has 6 numbers; --pose-format xyz-qwxyz needs 7"),
        ("1,0,0,0, 0,2,0,0, 0,0,1,0, 0,0,0,1\n", "matrix", "rotation part is not a rotation"),
        ("1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,1,1\n", "matrix", "last matrix row"),
        ("1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1\n1,2,x\n", "matrix", "line 2 is not a row of numbers"),
        ("", "matrix", "no poses found"),
    ],
)
def test_bad_pose_files(tmp_path, content, fmt, fragment):
    p = tmp_path / "poses.csv"
    p.write_text(content)
    with pytest.raises(InputError) as e:
        load_poses(str(p), fmt)
    assert fragment in str(e.value)
    assert "\n" not in str(e.value)


# ------------------------------------------------------------------------------------------
# Camera files and YAML

OPENCV_YAML_OLD = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.2500000000000000e+02, 0., 3.2150000000000000e+02, 0.,
       5.2300000000000000e+02, 2.3820000000000000e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -1.5e-01, 5.0e-02, 8.0e-04, -5.0e-04, 0. ]
"""

ROS_CALIB_YAML = """image_width: 1280
image_height: 720
camera_name: cam  # a comment
camera_matrix:
  rows: 3
  cols: 3
  data: [698.3, 0.0, 633.0, 0.0, 698.3, 369.2, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.17, 0.028, 0.0, 0.00013, -0.00028]
"""

ROS_ECHO_YAML = """header:
  seq: 7
  stamp:
    secs: 0
    nsecs: 0
  frame_id: "camera_optical"
height: 720
width: 1280
distortion_model: "plumb_bob"
D: [-0.17, 0.028, 0.0, 0.00013, -0.00028]
K: [698.3, 0.0, 633.0, 0.0, 698.3, 369.2, 0.0, 0.0, 1.0]
R:
- 1.0
- 0.0
- 0.0
- 0.0
- 1.0
- 0.0
- 0.0
- 0.0
- 1.0
roi: {x_offset: 0, y_offset: 0, height: 0, width: 0, do_rectify: False}
---
"""


def test_yaml_subset_parser_reads_camera_files():
    old = parse_yaml_subset(OPENCV_YAML_OLD)
    assert old["image_width"] == 640 and old["camera_matrix"]["rows"] == 3
    assert old["camera_matrix"]["data"][4] == 523.0 and len(old["camera_matrix"]["data"]) == 9
    echo = parse_yaml_subset(ROS_ECHO_YAML)
    assert echo["header"]["frame_id"] == "camera_optical" and echo["header"]["stamp"]["nsecs"] == 0
    assert echo["R"] == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert echo["roi"] == {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}
    assert parse_yaml_subset(ROS_CALIB_YAML)["camera_name"] == "cam"
    try:
        import yaml  # noqa: F401
    except ImportError:
        return
    for text in (OPENCV_YAML_OLD, ROS_CALIB_YAML, ROS_ECHO_YAML):
        assert parse_yaml_subset(text) == read_yaml(text)


@pytest.mark.parametrize("hide_pyyaml", [False, True])
@pytest.mark.parametrize("text, K00, w, d0", [
    (OPENCV_YAML_OLD, 525.0, 640, -0.15), (ROS_CALIB_YAML, 698.3, 1280, -0.17), (ROS_ECHO_YAML, 698.3, 1280, -0.17)])
def test_camera_files(tmp_path, monkeypatch, hide_pyyaml, text, K00, w, d0):
    if hide_pyyaml:
        monkeypatch.setitem(sys.modules, "yaml", None)  # import yaml -> ImportError: the fallback parser
    p = tmp_path / "cam.yaml"
    p.write_text(text)
    cam = load_camera(str(p))
    assert cam.K.shape == (3, 3) and cam.K[0, 0] == K00 and cam.K[2, 2] == 1.0
    assert cam.width == w and cam.dist.shape == (5,) and cam.dist[0] == d0 and cam.model == "pinhole"


def test_camera_json_ros2_and_fisheye(tmp_path):
    p = tmp_path / "cam.json"
    p.write_text(json.dumps({"camera_matrix": {"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d",
                                               "data": [500, 0, 320, 0, 500, 240, 0, 0, 1]},
                             "distortion_coefficients": [[0.1, 0.01, 0, 0]], "image_width": 640, "image_height": 480}))
    cam = load_camera(str(p))
    assert cam.dist.tolist() == [0.1, 0.01, 0, 0] and cam.height == 480
    p2 = tmp_path / "ros2.yaml"
    p2.write_text("width: 0\nheight: 0\nk: [500., 0, 320, 0, 500, 240, 0, 0, 1]\nd: []\ndistortion_model: plumb_bob\n")
    cam2 = load_camera(str(p2))
    assert cam2.width is None and not np.any(cam2.dist)
    p3 = tmp_path / "fish.yaml"
    p3.write_text("K: [400, 0, 320, 0, 400, 240, 0, 0, 1]\nD: [0.01, 0.002, 0.0, 0.0]\ndistortion_model: equidistant\n")
    assert load_camera(str(p3)).model == "fisheye"


def test_undistortion_round_trip_and_agrees_with_numpy_model():
    cv2 = need_cv2()  # noqa: F841
    from bbhec.camera import undistort_points  # the package's independent numpy implementation
    from bbhec.match.render import default_camera

    cam = default_camera()
    uv = np.random.default_rng(1).uniform([0, 0], [640, 480], (500, 2))
    xy = cam.undistort(uv)
    np.testing.assert_allclose(cam.project(xy), uv, atol=1e-6)
    ref, res = undistort_points(uv, cam.K, cam.dist)
    assert res.max() < 1e-12
    np.testing.assert_allclose(xy, ref, atol=1e-9)
    # and the distortion is not negligible (else the checks above would prove nothing)
    lin = (uv - cam.K[:2, 2]) / np.diag(cam.K)[:2]
    assert np.abs(lin - xy).max() * 525 > 20


# ------------------------------------------------------------------------------------------
# Pairs and image folders


def test_pair_selection(tmp_path):
    names = ["a.png", "b.png", "c.png", "d.png"]
    assert select_pairs("consecutive", names, [True, False, True, True]) == [(0, 2), (2, 3)]
    assert select_pairs("all", names, [True] * 4) == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    f = tmp_path / "pairs.txt"
    f.write_text("# i j\n0 3\nb.png, c\n")
    assert select_pairs(str(f), names, [True] * 4) == [(0, 3), (1, 2)]
    f.write_text("0 4\n")
    with pytest.raises(InputError, match=r"view 4 out of range \(0..3\)"):
        select_pairs(str(f), names, [True] * 4)
    with pytest.raises(InputError, match="not 'nearest:K', 'consecutive', 'all', 'rotation:LO-HI' or an existing file"):
        select_pairs(str(tmp_path / "nope.txt"), names, [True] * 4)


def test_nearest_pairs_spec_and_order():
    from bbhec.match.pairs import DEFAULT_PAIRS, generated, nearest_k, neighbour_order
    from bbhec.match.pipeline import MatchOptions

    assert nearest_k("nearest:3") == 3 and nearest_k(" nearest:12 ") == 12 and nearest_k("all") is None
    for bad in ("nearest:0", "nearest:", "nearest:2.5", "nearest:x"):
        with pytest.raises(InputError, match="nearest:K needs a whole number K >= 1") as e:
            nearest_k(bad)
        assert e.value.key == "pairs"
    assert generated("nearest:3") and not generated("pairs.txt")
    # The defaults per mode, and a malformed K named by the options' check.
    assert MatchOptions().pairs_in_effect() == DEFAULT_PAIRS["natural"] == "nearest:3"
    assert MatchOptions(board="chessboard:9x7").pairs_in_effect() == "consecutive"
    with pytest.raises(InputError, match="nearest:K"):
        MatchOptions(pairs="nearest:0").check()
    # Views about z: 0°, 10°, 25°, 45°, 0.5° (view 4 is under the 1° minimum from view 0).
    def rz(deg):
        c, s_ = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        T = np.eye(4)
        T[:2, :2] = [[c, -s_], [s_, c]]
        return T

    T = np.stack([rz(a) for a in (0, 10, 25, 45, 0.5)])
    order = neighbour_order(T, [True, True, True, False, True], 1.0)
    assert sorted(order) == [0, 1, 2, 4]  # view 3 is not usable
    assert [u for u, _ in order[0]] == [1, 2]  # 4 is 0.5° away: under the minimum
    assert [u for u, _ in order[1]] == [4, 0, 2]  # 9.5°, 10°, 15°
    assert order[1][0][1] == pytest.approx(9.5)


def test_nearest_walk_tries_the_next_nearest_and_leaves_out_rejected_pairs():
    """walk_nearest on views about z at 0, 10, 20, ..., 70°: pairs with view 5 fail their own
    tests; after the first round the hand-eye check rejects (1, 2), so views 1 and 2 try their
    next nearest; the note names view 5 (every other view tried)."""
    from bbhec.match.pairs import NEAREST_TRIES_PER_K, walk_nearest

    def rz(deg):
        c, s_ = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        T = np.eye(4)
        T[:2, :2] = [[c, -s_], [s_, c]]
        return T

    T = np.stack([rz(10 * v) for v in range(8)])
    order = neighbour_order_of(T)
    tried = []

    def test_pair(i, j):
        tried.append((i, j))
        return 5 not in (i, j)

    calls = []

    def rejected_by_fit():
        calls.append(len(tried))
        return {(1, 2)}

    walk = walk_nearest(order, 2, test_pair, rejected_by_fit)
    assert len(set(tried)) == len(tried) == walk.tried  # each pair tried once
    assert walk.rejected == {(1, 2)} and len(calls) == 2  # the second round changed nothing new
    ok = {p for p, passed in walk.outcome.items() if passed and p not in walk.rejected}
    for v in set(range(8)) - {5}:
        assert sum(v in p for p in ok) >= 2, (v, ok)
    # Round 2: view 1 (kept 0-1, 1-2 rejected) tries its next nearest, 3; view 2 already has 0-2.
    assert tried[calls[0]:] == [(1, 3)]
    assert all(walk.outcome[(min(5, u), max(5, u))] is False for u in range(8) if u != 5)
    assert walk.budget == NEAREST_TRIES_PER_K * 2 * 8 and not walk.spent
    note = walk.note(order, sorted(ok), 2, [f"v{v}" for v in range(8)])
    assert note.startswith("pairs nearest:2: view 5 (v5) 0 kept of 7 tried") and "every other view tried" in note
    # Where every pair fails: all 28 pairs once within a budget of 4 x 2 x 8; of 20 views'
    # 190 pairs, a budget of 4 x 1 x 20 runs out, and the note says so.
    none = walk_nearest(order, 2, lambda i, j: False, lambda: None)
    assert none.tried == 28 and not none.spent
    order20 = neighbour_order_of(np.stack([rz(5 * v) for v in range(20)]))
    spent = walk_nearest(order20, 1, lambda i, j: False, lambda: None)
    assert spent.tried == spent.budget == 80 and spent.spent
    assert "(the budget of 80 tries, 4 per view, was spent)" in spent.note(order20, [], 1, [str(v) for v in range(20)])


def neighbour_order_of(T):
    from bbhec.match.pairs import neighbour_order

    return neighbour_order(T, [True] * len(T), 1.0)


def test_pairs_by_robot_rotation():
    """rotation:LO-HI: every pair of usable views whose robot rotation is within the window,
    in order; a bad window or an empty one is an InputError naming --pairs."""
    from bbhec.geometry import R_from_rotvec, make_T

    names = [f"{k}.png" for k in range(4)]
    angles = [0.0, 10.0, 25.0, 60.0]                # about one axis: pair angles are differences
    T = np.array([make_T(R_from_rotvec(np.radians([0.0, 0.0, a])), [0.1 * k, 0.0, 0.0])
                  for k, a in enumerate(angles)])
    assert select_pairs("rotation:8-30", names, [True] * 4, T) == [(0, 1), (0, 2), (1, 2)]
    assert select_pairs("rotation:8-30", names, [True, False, True, True], T) == [(0, 2)]
    assert select_pairs("rotation: 30 - 60", names, [True] * 4, T) == [(0, 3), (1, 3), (2, 3)]
    for bad in ("rotation:30-8", "rotation:8", "rotation:a-b", "rotation:10-200"):
        with pytest.raises(InputError, match="rotation:LO-HI needs degrees") as e:
            select_pairs(bad, names, [True] * 4, T)
        assert e.value.key == "pairs"
    with pytest.raises(InputError, match="no two usable views are 70-80° apart"):
        select_pairs("rotation:70-80", names, [True] * 4, T)


def test_image_names_that_sort_ambiguously_are_refused(tmp_path):
    for n in ("img1.png", "img2.png", "img10.png", "notes.txt"):
        (tmp_path / n).write_bytes(b"x")
    with pytest.raises(InputError, match="sort differently as text and by number"):
        list_images(str(tmp_path))
    os.remove(tmp_path / "img10.png")
    assert list_images(str(tmp_path)) == ["img1.png", "img2.png"]


# ------------------------------------------------------------------------------------------
# The command: every bad input -> exit 3 and one clear line


@pytest.fixture()
def inputs(tmp_path):
    """A minimal valid input set (3 images, 3 poses, an OpenCV camera file)."""
    cv2 = need_cv2()
    img = tmp_path / "imgs"
    img.mkdir()
    for k in range(3):
        cv2.imwrite(str(img / f"{k:03d}.png"), np.full((48, 64), 100 + k, np.uint8))
    poses = tmp_path / "poses.csv"
    poses.write_text("\n".join(",".join(_f(_T(_rot_z(20 * k), [0.1 * k, 0, 0]).reshape(-1))) for k in range(3)))
    cam = tmp_path / "cam.yaml"
    cam.write_text(OPENCV_YAML_OLD.replace("640", "64").replace("480", "48"))
    return {"dir": tmp_path, "images": str(img), "poses": str(poses), "camera": str(cam), "out": str(tmp_path / "c.npz")}


def _fails(cli, inputs, fragment, *extra, images=None, poses=None, camera=None):
    code, out, err = cli("match", images or inputs["images"], "--poses", poses or inputs["poses"],
                         "--camera", camera or inputs["camera"], "--out", inputs["out"], *extra)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 3, (code, out, err)
    assert len(lines) == 1 and lines[0].startswith("bbhec: error: "), err
    assert fragment in lines[0], lines[0]
    assert not os.path.exists(inputs["out"])
    return lines[0]


def test_bad_image_folders(cli, inputs):
    _fails(cli, inputs, "does not exist or is not a folder", images=str(inputs["dir"] / "missing"))
    empty = inputs["dir"] / "empty"
    empty.mkdir()
    (empty / "readme.txt").write_text("no images here")
    _fails(cli, inputs, "holds no images (.png, .jpg, .jpeg, .bmp)", images=str(empty))


def test_pose_count_mismatch(cli, inputs):
    p = inputs["dir"] / "two.csv"
    p.write_text("\n".join(open(inputs["poses"]).read().splitlines()[:2]))
    _fails(cli, inputs, "has 2 poses but", poses=str(p))


def test_bad_camera_files(cli, inputs):
    d = inputs["dir"]
    _fails(cli, inputs, "does not exist", camera=str(d / "nope.yaml"))
    (d / "bad.yaml").write_text("camera_matrix: [1, 2\n  foo: : :\n")
    _fails(cli, inputs, "is not valid YAML/JSON", camera=str(d / "bad.yaml"))
    (d / "nok.yaml").write_text("distortion_coefficients: [0, 0, 0, 0, 0]\nimage_width: 64\nimage_height: 48\n")
    assert "'camera_matrix'" in _fails(cli, inputs, "missing intrinsics key 'camera_matrix'", camera=str(d / "nok.yaml"))
    (d / "nod.yaml").write_text("K: [500, 0, 32, 0, 500, 24, 0, 0, 1]\n")
    _fails(cli, inputs, "missing distortion key 'distortion_coefficients'", camera=str(d / "nod.yaml"))
    (d / "k8.yaml").write_text("K: [500, 0, 32, 0, 500, 24, 0, 0]\nD: []\n")
    _fails(cli, inputs, "'K' must have 9 numbers (3x3), got 8", camera=str(d / "k8.yaml"))
    (d / "model.yaml").write_text("K: [500, 0, 32, 0, 500, 24, 0, 0, 1]\nD: [0, 0, 0, 0, 0]\ndistortion_model: kannala\n")
    _fails(cli, inputs, "unsupported distortion_model 'kannala'", camera=str(d / "model.yaml"))
    (d / "size.yaml").write_text("K: [500, 0, 32, 0, 500, 24, 0, 0, 1]\nD: []\nwidth: 640\nheight: 480\n")
    _fails(cli, inputs, "is 64x48 but", camera=str(d / "size.yaml"))


def test_bad_pose_flags(cli, inputs):
    q = inputs["dir"] / "q.csv"
    q.write_text("0,0,0,0,0,0,1\n0.1,0,0,0,0,0,1\n0.2,0,0,0,0,0.1,0.995\n")
    _fails(cli, inputs, "pass --pose-format xyz-qxyzw (x y z qx qy qz qw) or xyz-qwxyz", poses=str(q))
    _fails(cli, inputs, "unknown quaternion order --pose-format 'xyz-qzyxw'", "--pose-format", "xyz-qzyxw", poses=str(q))
    q.write_text("0,0,0,0,0,0,1\n0.1,0,0,0,0,0,1\n0.2,0,0,0,0,0.5,0.995\n")
    _fails(cli, inputs, "row 2 (line 3): quaternion has norm 1.11356, not 1", "--pose-format", "xyz-qxyzw", poses=str(q))
    _fails(cli, inputs, "--units 'inch': use m or mm", "--units", "inch")
    for bad in ("0", "-1", "nan", "181"):
        _fails(cli, inputs, "--max-rotation-mismatch must be an angle in (0, 180] degrees", "--max-rotation-mismatch", bad)
    _fails(cli, inputs, "--setup 'eye-on-hand'", "--setup", "eye-on-hand")


@pytest.mark.parametrize("spec, fragment", [
    ("hexboard:9x6", "unknown board type 'hexboard'"),
    ("chessboard", "missing COLSxROWS"),
    ("chessboard:9by6", "size '9by6' is not COLSxROWS"),
    ("chessboard:1x6", "at least 2x3 inner corners"),
    ("chessboard:9x6:-2", "SQUARE must be positive"),
    ("charuco:5x7:0.04", "charuco needs COLSxROWS:SQUARE:MARKER:DICT"),
    ("charuco:5x7:0.04:0.05:DICT_4X4_50", "MARKER (0.05) must be smaller than SQUARE (0.04)"),
    ("charuco:5x7:0.04:0.03:DICT_9X9_50", "unknown ArUco dictionary 'DICT_9X9_50'"),
    ("charuco:12x12:0.04:0.03:DICT_4X4_50", "needs 73 markers but DICT_4X4_50 has 50"),
])
def test_bad_board_specs(cli, inputs, spec, fragment):
    line = _fails(cli, inputs, fragment, "--board", spec)
    assert f"bad --board {spec!r}" in line


def test_missing_opencv_message(cli, inputs, monkeypatch):
    monkeypatch.setitem(sys.modules, "cv2", None)
    code, out, err = cli("match", inputs["images"], "--poses", inputs["poses"], "--camera", inputs["camera"],
                         "--out", inputs["out"])
    assert code == 2
    assert err.strip() == "bbhec: error: bbhec match needs OpenCV: pip install 'bbhec[vision]'"


def test_missing_output_folder_is_a_usage_error(cli, inputs):
    code, _, err = cli("match", inputs["images"], "--poses", inputs["poses"], "--camera", inputs["camera"],
                       "--out", str(inputs["dir"] / "no" / "c.npz"))
    assert code == 2 and "does not exist" in err


def test_featureless_images_fail_with_the_pair_reasons(cli, inputs):
    # Flat images have no SIFT keypoints: no pair is usable, the file is not written.
    code, out, err = cli("match", inputs["images"], "--poses", inputs["poses"], "--camera", inputs["camera"],
                         "--out", inputs["out"])
    assert code == 3
    assert "only 0 of 3 pairs are usable" in err and "0 matches < --min-matches 20" in err
    assert "skipped: 0 matches" in err  # the summary table precedes the error line
    assert not os.path.exists(inputs["out"])


def test_board_never_found(cli, inputs):
    # flat images: no chessboard anywhere -> one line that points at the spec, exit 3
    _fails(cli, inputs, "--board chessboard:9x6: the board is usable in 0 of 3 images; check COLSxROWS",
           "--board", "chessboard:9x6", "-q")

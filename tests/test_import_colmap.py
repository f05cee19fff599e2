"""bbhec import colmap (issue 13 item 1).

* A COLMAP text model written here (known X, an OPENCV camera, 0.3 px noise): the import pairs
  images and poses by name (a name column, or rows in the order of an image folder) or by
  timestamp, and solves to the truth; the camera-model mapping agrees with pycolmap's own
  unprojection for every supported model; an unsupported model, a model folder that is not a
  model, or poses paired the wrong way round are refused with exit 3 and nothing written.
* The shared koide_calib_a images reconstructed by pycolmap itself (extract, exhaustive match,
  incremental mapping, one thread), imported and solved (30 s limit): within the
  tolerance of test_match_real.py's match + solve (1.2° / 12 mm of X_reference; bbhec match +
  solve measured 0.70° / 7.0 mm; this import, single-threaded so that every run reconstructs
  the same model, 1082 points, 43 motions (each view's 3 nearest): 0.89° / 6.6 mm, consecutive
  pairs (16 motions) 1.00° / 8.3 mm; about 40-70 s of reconstruction).  It
  also needs the Rust extension; set BBHEC_SKIP_COLMAP_RECONSTRUCTION=1 to leave it out locally.

Skipped with a reason when pycolmap (or OpenCV, or the data) is missing; failures when CI=true.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from test_import_rosbag import IN_CI, _need, _rot_err_deg  # shared helpers (tests/ is on sys.path)


@pytest.fixture(scope="module")
def pycolmap():
    _need("cv2", "OpenCV, extra bbhec[vision]")
    return _need("pycolmap", "extra bbhec[import]")


def _num(x) -> str:
    return repr(float(x))


OPENCV_PARAMS = [610.0, 612.0, 322.0, 241.0, -0.12, 0.03, 0.0007, -0.0004]  # COLMAP convention (+0.5 px)


def write_text_model(folder, *, n_views=8, n_points=400, noise_px=0.3, model="OPENCV", params=None, seed=0,
                     names=None):
    """A COLMAP text model of random points seen from orbit poses; returns the truth."""
    from scipy.spatial.transform import Rotation

    from bbhec.match import Camera
    from bbhec.match import render as rd

    rng = np.random.default_rng(seed)
    params = OPENCV_PARAMS if params is None else params
    fx, fy, cx, cy, k1, k2, p1, p2 = OPENCV_PARAMS
    cam = Camera(K=np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]]),
                 dist=np.array([k1, k2, p1, p2, 0.0]), model="pinhole", width=640, height=480)
    X = rd.default_X()
    T_wc = rd.orbit_poses(n_views, seed=seed + 1)  # camera poses in the world (= base) frame
    T_bg = T_wc @ np.linalg.inv(X)
    P = rng.uniform([-0.35, -0.3, 0.0], [0.35, 0.4, 0.25], (n_points, 3))
    names = names or [f"img_{v:03d}.png" for v in range(n_views)]
    os.makedirs(folder, exist_ok=True)
    obs = {p: [] for p in range(n_points)}
    lines = ["# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME"]
    for v in range(n_views):
        T_cw = np.linalg.inv(T_wc[v])
        pc = P @ T_cw[:3, :3].T + T_cw[:3, 3]
        xy = pc[:, :2] / pc[:, 2:3]
        uv = cam.project(xy) + 0.5 + rng.normal(0, noise_px, (n_points, 2))
        vis = (pc[:, 2] > 0.05) & (uv[:, 0] > 0) & (uv[:, 0] < 640) & (uv[:, 1] > 0) & (uv[:, 1] < 480)
        q = Rotation.from_matrix(T_cw[:3, :3]).as_quat()  # x y z w
        t = T_cw[:3, 3]
        lines.append(f"{v + 1} " + " ".join(map(_num, [q[3], q[0], q[1], q[2], *t])) + f" 1 {names[v]}")
        pts = []
        for k, p in enumerate(np.flatnonzero(vis)):
            pts.append(f"{_num(uv[p, 0])} {_num(uv[p, 1])} {p + 1}")
            obs[p].append((v + 1, k))
        lines.append(" ".join(pts))
    with open(os.path.join(folder, "images.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(os.path.join(folder, "cameras.txt"), "w") as f:
        f.write(f"1 {model} 640 480 " + " ".join(repr(float(x)) for x in params) + "\n")
    with open(os.path.join(folder, "points3D.txt"), "w") as f:
        for p in range(n_points):
            if obs[p]:
                track = " ".join(f"{i} {k}" for i, k in obs[p])
                f.write(f"{p + 1} {' '.join(map(_num, P[p]))} 128 128 128 {_num(rng.uniform(0.1, 1.0))} {track}\n")
    return {"X": X, "T_base_gripper": T_bg, "names": names}


def _write_named_poses(path, names, T):
    with open(path, "w") as f:
        f.write("name,T_base_gripper (16 numbers, row-major)\n")
        for n, Tk in zip(names, T):
            f.write(n + "," + ",".join(repr(float(x)) for x in Tk.reshape(-1)) + "\n")


def _solve_X(path):
    import bbhec

    sol = bbhec.solve(bbhec.load_corr(path), bbhec.Options(time_limit_s=10, rel_tol=1e-2))
    return np.asarray(sol.X)


def test_text_model_with_named_poses_solves_to_the_truth(pycolmap, cli, tmp_path, core):
    truth = write_text_model(tmp_path / "model")
    poses = tmp_path / "poses.csv"
    _write_named_poses(poses, truth["names"][::-1], truth["T_base_gripper"][::-1])  # order must not matter
    out = tmp_path / "corr.npz"
    code, stdout, err = cli("import", "colmap", tmp_path / "model", "--poses", poses, "--out", out)
    assert code == 0, err
    a = dict(np.load(out, allow_pickle=False))
    assert list(a["image_files"]) == truth["names"]
    # The default pairs (nearest:3, as bbhec match): every pair here passes, so they are the
    # union of each view's 3 nearest views in robot rotation.
    from bbhec.match.pairs import neighbour_order

    order = neighbour_order(truth["T_base_gripper"], [True] * 8, 1.0)
    want = {(min(u, v), max(u, v)) for v, near in order.items() for u, _ in near[:3]}
    assert {tuple(p) for p in a["pairs"]} == want and len(want) > 7
    assert [tuple(p) for p in a["pairs"]] == sorted(want)
    np.testing.assert_allclose(a["T_base_gripper"], truth["T_base_gripper"], atol=1e-12)
    assert str(a["colmap_camera_model"]) == "OPENCV" and str(a["distortion_model"]) == "pinhole"
    np.testing.assert_allclose(a["camera_matrix"][:2, 2], [321.5, 240.5])  # OpenCV pixel convention
    # R_cam_rel is the truth's camera motion (the model's poses are exact here).
    X, T = truth["X"], truth["T_base_gripper"]
    for m, (i, j) in enumerate(a["pairs"]):
        A = np.linalg.inv(X) @ np.linalg.inv(T[i]) @ T[j] @ X
        assert _rot_err_deg(a["R_cam_rel"][m], A) < 1e-6
    assert "wrote" in stdout and float(a["inlier_threshold_deg"]) > 0
    Y = _solve_X(out)
    assert _rot_err_deg(Y, X) < 0.1 and np.linalg.norm(Y[:3, 3] - X[:3, 3]) < 0.002


def test_nearest_pairs_route_around_a_bad_pose(pycolmap, cli, tmp_path):
    """A view whose robot pose is wrong (turned 20° about the gripper's z): its pairs fail the
    rotation checks, so with nearest:2 it tries every other view and is named in the notes;
    every other view keeps 2 pairs, and consecutive pairs lose both of its motions."""
    from scipy.spatial.transform import Rotation

    truth = write_text_model(tmp_path / "model", n_views=9, seed=3)
    T = truth["T_base_gripper"].copy()
    T[4, :3, :3] = T[4, :3, :3] @ Rotation.from_euler("z", 20, degrees=True).as_matrix()
    poses = tmp_path / "poses.csv"
    _write_named_poses(poses, truth["names"], T)
    out = tmp_path / "near.npz"
    code, stdout, err = cli("import", "colmap", tmp_path / "model", "--poses", poses, "--pairs", "nearest:2",
                            "--out", out)
    assert code == 0, err
    pairs = np.load(out)["pairs"]
    per_view = np.bincount(pairs.reshape(-1), minlength=9)
    assert per_view[4] == 0 and (np.delete(per_view, 4) >= 2).all(), per_view
    assert "view 4 (img_004.png) 0 kept of 8 tried" in stdout + err
    # Every pose inverted (another convention): the angles agree, the rotation fit does not; the
    # import goes through and leaves the reading to bbhec solve's convention check.
    inv = tmp_path / "inverted.csv"
    _write_named_poses(inv, truth["names"], np.linalg.inv(truth["T_base_gripper"]))
    code, stdout, err = cli("import", "colmap", tmp_path / "model", "--poses", inv, "--out", tmp_path / "inv.npz")
    assert code == 0 and "hand-eye rotation check not applied" in stdout, err
    out2 = tmp_path / "cons.npz"
    code, stdout, err = cli("import", "colmap", tmp_path / "model", "--poses", poses, "--pairs", "consecutive",
                            "--out", out2)
    assert code == 0, err
    assert len(np.load(out2)["pairs"]) == 6  # 8 consecutive pairs less the two with view 4


def test_quaternions_read_in_the_wrong_order_are_refused(pycolmap, cli, tmp_path, core):
    """Named rows ``name, x y z qx qy qz qw`` read as xyz-qwxyz: every pair passes the angle
    test but no hand-eye rotation fits; read the other way they do, so the import is refused
    naming the --pose-format (exit 3, nothing written), and read right it solves."""
    from scipy.spatial.transform import Rotation

    truth = write_text_model(tmp_path / "model")
    poses = tmp_path / "poses.csv"
    with open(poses, "w") as f:
        for n, T in zip(truth["names"], truth["T_base_gripper"]):
            f.write(n + "," + ",".join(repr(float(v)) for v in [*T[:3, 3], *Rotation.from_matrix(T[:3, :3]).as_quat()])
                    + "\n")
    out = tmp_path / "corr.npz"
    code, _, err = cli("import", "colmap", tmp_path / "model", "--poses", poses, "--pose-format", "xyz-qwxyz",
                       "--out", out, "-q")
    assert code == 3 and not out.exists() and err.count("\n") == 1, err
    assert "pass --pose-format xyz-qxyzw (the quaternion order is never guessed)" in err
    code, _, err = cli("import", "colmap", tmp_path / "model", "--poses", poses, "--pose-format", "xyz-qxyzw",
                       "--out", out, "-q")
    assert code == 0, err
    np.testing.assert_allclose(np.load(out)["T_base_gripper"], truth["T_base_gripper"], atol=1e-9)


def test_poses_in_image_folder_order_and_by_timestamp(pycolmap, cli, tmp_path):
    names = [f"{1700000000 + 0.5 * v:.3f}.png" for v in range(8)]
    truth = write_text_model(tmp_path / "model", names=names, n_points=150)
    T = truth["T_base_gripper"]
    # By name, rows in the sorted order of an image folder.
    img = tmp_path / "images"
    img.mkdir()
    for n in names:
        (img / n).write_bytes(b"")
    rows = tmp_path / "rows.csv"
    np.savetxt(rows, T.reshape(8, 16), delimiter=",")
    out = tmp_path / "a.npz"
    code, _, err = cli("import", "colmap", tmp_path / "model", "--poses", rows, "--images", img, "--out", out, "-q")
    assert code == 0, err
    np.testing.assert_allclose(np.load(out)["T_base_gripper"], T, atol=1e-12)
    # The model alone holds one image per row, in name order: the same.
    code, _, err = cli("import", "colmap", tmp_path / "model", "--poses", rows, "--out", tmp_path / "b.npz", "-q")
    assert code == 0, err
    # By timestamp: rows at the image times and in between; the last image is after the last row.
    from bbhec.importers.interpolate import PoseTrack

    t = 1700000000 + 0.5 * np.arange(8)
    t_rows = np.r_[t[:-1], t[:-2] + 0.25]
    T_rows = np.concatenate([T[:-1], PoseTrack(t[:-1], T[:-1]).at(t[:-2] + 0.25)])
    timed = tmp_path / "timed.csv"
    with open(timed, "w") as f:
        for tk, Tk in zip(t_rows, T_rows):
            f.write(_num(tk) + " " + " ".join(map(_num, Tk.reshape(-1))) + "\n")
    out = tmp_path / "c.npz"
    code, stdout, err = cli("import", "colmap", tmp_path / "model", "--poses", timed, "--pair-by", "timestamp",
                            "--out", out)
    assert code == 0, err
    c = np.load(out)
    assert list(c["image_files"]) == names[:-1] and "1 images lie outside the poses' time range" in stdout
    np.testing.assert_allclose(c["T_base_gripper"], T[:-1], atol=1e-9)


@pytest.mark.parametrize("model,params", [
    ("SIMPLE_PINHOLE", [600, 320, 240]),
    ("PINHOLE", [600, 605, 320, 240]),
    ("SIMPLE_RADIAL", [600, 320, 240, -0.1]),
    ("RADIAL", [600, 320, 240, -0.1, 0.02]),
    ("OPENCV", OPENCV_PARAMS),
    ("FULL_OPENCV", [600, 605, 320, 240, -0.1, 0.02, 0.001, -0.0005, 0.003, 0.01, -0.002, 0.001]),
    ("SIMPLE_RADIAL_FISHEYE", [400, 320, 240, 0.05]),
    ("RADIAL_FISHEYE", [400, 320, 240, 0.05, -0.01]),
    ("OPENCV_FISHEYE", [400, 402, 320, 240, 0.05, -0.01, 0.002, -0.001]),
])
def test_camera_models_agree_with_pycolmap(pycolmap, model, params):
    from bbhec.importers.colmap import SUPPORTED_MODELS, camera_from_colmap

    assert model in SUPPORTED_MODELS
    cam = pycolmap.Camera(model=model, width=640, height=480, params=params, camera_id=1)
    ours = camera_from_colmap(cam)
    uv = np.stack(np.meshgrid(np.linspace(5, 635, 9), np.linspace(5, 475, 7)), -1).reshape(-1, 2)
    np.testing.assert_allclose(ours.undistort(uv - 0.5), cam.cam_from_img(uv), atol=1e-7)


def test_refusals_exit_3_nothing_written(pycolmap, cli, tmp_path):
    truth = write_text_model(tmp_path / "model", n_points=120)
    poses = tmp_path / "poses.csv"
    _write_named_poses(poses, truth["names"], truth["T_base_gripper"])
    out = tmp_path / "x.npz"
    fov = write_text_model(tmp_path / "fov", n_points=60, model="FOV", params=[600, 600, 320, 240, 0.9])
    assert fov
    cases = [
        (tmp_path / "fov", poses, "COLMAP camera model FOV"),
        (tmp_path, poses, "is not a COLMAP sparse model"),
        (tmp_path / "nowhere", poses, "does not exist"),
        (tmp_path / "model", tmp_path / "no_poses.csv", "does not exist"),
    ]
    # Poses paired the wrong way round: each image gets another image's pose.  The default
    # nearest:3 tries every pair; 2 of 28 agree with the robot's rotation angle by chance.
    wrong = tmp_path / "wrong.csv"
    _write_named_poses(wrong, truth["names"], truth["T_base_gripper"][[1, 5, 0, 7, 2, 6, 3, 4]])
    cases.append((tmp_path / "model", wrong, "26 of 28 image pairs rotate by another angle than the robot"))
    cases.append((tmp_path / "model", wrong, "is each image paired with its own pose"))
    for model, p, named in cases:
        code, _, err = cli("import", "colmap", model, "--poses", p, "--out", out, "-q")
        assert code == 3 and named in err and err.count("\n") == 1, (named, err)
        assert not out.exists()


# ------------------------------------------------------------------ pycolmap's own reconstruction


@pytest.mark.skipif(os.environ.get("BBHEC_SKIP_COLMAP_RECONSTRUCTION", "") == "1",
                    reason="BBHEC_SKIP_COLMAP_RECONSTRUCTION=1")
def test_koide_reconstruction_imports_and_solves(pycolmap, shared_data, cli, tmp_path, core):
    import time

    import bbhec

    d = shared_data / "images" / "koide_calib_a"
    if not d.is_dir():
        if IN_CI:
            pytest.fail(f"{d} is absent (CI=true: required)", pytrace=False)
        pytest.skip(f"{d} is absent")
    from bbhec.match import list_images, load_camera

    names = list_images(str(d))
    K = load_camera(str(d / "camera_info.yaml"))
    pycolmap.logging.minloglevel = 2  # warnings and errors only
    t0 = time.time()
    db = tmp_path / "db.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "OPENCV"  # a prior from camera_info (COLMAP's pixel convention), refined by the BA
    reader.camera_params = ",".join(repr(float(x)) for x in
                                    [K.K[0, 0], K.K[1, 1], K.K[0, 2] + 0.5, K.K[1, 2] + 0.5, *K.dist[:4]])
    # One thread everywhere: COLMAP's multi-threaded reconstruction is not reproducible, and on
    # a loaded machine it registered a different model (15 motions instead of 17, X 17.7 mm off
    # where an idle run gave 8.6 mm); single-threaded it is the same model on every run.
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.sift.max_num_features = 4000
    extraction.num_threads = 1
    pycolmap.extract_features(db, str(d), image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = 1
    pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.random_seed = 0
    mapping.num_threads = 1
    recs = pycolmap.incremental_mapping(db, str(d), str(tmp_path / "sparse"), mapping)
    t_rec = time.time() - t0
    best = max(recs, key=lambda k: recs[k].num_reg_images())
    model = tmp_path / "sparse" / str(best)
    out = tmp_path / "corr.npz"
    code, _, err = cli("import", "colmap", model, "--poses", d / "poses.csv", "--images", d, "--out", out, "-q")
    assert code == 0, err
    a = dict(np.load(out, allow_pickle=False))
    t1 = time.time()
    sol = bbhec.solve(bbhec.load_corr(out), bbhec.Options(time_limit_s=30))  # the refined X is there by then
    Y, X_ref = np.asarray(sol.X), np.loadtxt(d / "X_reference.txt")
    rot, trans = _rot_err_deg(Y, X_ref), float(np.linalg.norm(Y[:3, 3] - X_ref[:3, 3]))
    print(f"\nkoide_calib_a via pycolmap: reconstruction {t_rec:.0f} s ({recs[best].num_reg_images()} of {len(names)} "
          f"images registered, {recs[best].num_points3D()} points), import: {len(a['pairs'])} motions, "
          f"{len(a['x1'])} correspondences; solve {time.time() - t1:.0f} s ({sol.status}): X {rot:.3f}°, "
          f"{trans * 1e3:.1f} mm from X_reference")
    assert len(a["pairs"]) >= 30  # nearest:3 over 22 views
    assert rot < 1.2 and trans < 0.012  # test_match_real.py's tolerance for match + solve


def test_missing_package_is_a_usage_error(cli, tmp_path, monkeypatch):
    from bbhec.importers import MissingDependency
    from bbhec.importers import colmap as colmap_mod

    def missing(module, package, what):
        raise MissingDependency(f"{what} needs {package}: pip install {package} (or pip install 'bbhec[import]')")

    monkeypatch.setattr(colmap_mod, "require", missing)
    out = tmp_path / "x.npz"
    code, _, err = cli("import", "colmap", tmp_path, "--poses", tmp_path / "p.csv", "--out", out)
    assert code == 2 and "pip install pycolmap" in err and "bbhec[import]" in err and not out.exists()

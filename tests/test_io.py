"""load_corr / Problem.from_arrays: valid input, every bad-input case, undistortion."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

import bbhec
from bbhec import InputError, Problem, load_corr
from bbhec.camera import distort_points, normalised_to_pixels, undistort_points
from bbhec.geometry import R_from_rotvec, inv_T, make_T
from bbhec.io import save_corr
from bbhec.synth import make_arrays


def base_arrays(**kw):
    """A small valid corr.npz content (4 motions, 6 correspondences each)."""
    a = make_arrays(seed=3, motions=4, points=6, **kw)
    return {k: v for k, v in a.items()}


def write_raw(path, arrays):
    """np.savez without any validation (to create bad files)."""
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


# --------------------------------------------------------------------------------------
# valid input


def test_load_valid_file(tmp_path):
    a = base_arrays()
    p = write_raw(tmp_path / "c.npz", a)
    prob = load_corr(p)
    assert isinstance(prob, Problem)
    assert (prob.n_views, prob.n_motions, prob.n_corr) == (5, 4, 24)
    assert prob.setup == "eye-in-hand" and prob.units == "m" and prob.input_kind == "normalised"
    assert prob.sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    assert prob.path == str(p)
    # (N, 2) normalised coordinates become unit rays (x, y, 1)/norm.
    r = np.column_stack([a["x1"], np.ones(len(a["x1"]))])
    assert np.allclose(prob.rays1, r / np.linalg.norm(r, axis=1, keepdims=True), atol=1e-15)
    assert np.allclose(np.linalg.norm(prob.rays2, axis=1), 1.0)
    # Gripper motions B = inv(T_i) T_j.
    T = a["T_base_gripper"]
    B = inv_T(T[a["pairs"][:, 0]]) @ T[a["pairs"][:, 1]]
    assert np.allclose(prob.R_B, B[:, :3, :3]) and np.allclose(prob.t_B, B[:, :3, 3])
    assert np.array_equal(prob.X_true, a["X_true"])
    # Extra keys are kept, 0-d arrays as Python values.
    assert "x1_clean" in prob.extras and prob.extras["synth_seed"] == 3
    assert prob.pairs.dtype == np.int64 and prob.pair_index.dtype == np.int64


def test_extras_keep_X_reference_and_strings(tmp_path):
    a = base_arrays()
    a["X_reference"] = make_T(np.eye(3), [0.1, 0, 0])
    a["note"] = np.array("hello")
    prob = load_corr(write_raw(tmp_path / "c.npz", a))
    assert np.array_equal(prob.extras["X_reference"], a["X_reference"])
    assert prob.extras["note"] == "hello"


def test_rays_input_is_normalised(tmp_path):
    a = base_arrays(rays=True)
    scaled = a["x1"] * np.linspace(0.5, 3.0, len(a["x1"]))[:, None]
    a["x1"] = scaled
    prob = load_corr(write_raw(tmp_path / "c.npz", a))
    assert prob.input_kind == "rays"
    assert np.allclose(np.linalg.norm(prob.rays1, axis=1), 1.0, atol=1e-15)
    assert np.allclose(prob.rays1, scaled / np.linalg.norm(scaled, axis=1, keepdims=True))


def test_eye_to_hand_motions_use_inverted_poses(tmp_path):
    a = base_arrays(setup="eye-to-hand")
    prob = load_corr(write_raw(tmp_path / "c.npz", a))
    assert prob.setup == "eye-to-hand"
    P = np.linalg.inv(a["T_base_gripper"])
    B = np.linalg.inv(P[a["pairs"][:, 0]]) @ P[a["pairs"][:, 1]]
    assert np.allclose(prob.R_B, B[:, :3, :3], atol=1e-12)
    assert np.allclose(prob.t_B, B[:, :3, 3], atol=1e-12)
    # The file's poses are kept as given.
    assert np.array_equal(prob.T_base_gripper, a["T_base_gripper"])


def test_from_arrays_equals_load_corr(tmp_path):
    a = base_arrays(with_R_cam_rel=True)
    p = load_corr(write_raw(tmp_path / "c.npz", a))
    q = Problem.from_arrays(a["T_base_gripper"], a["pairs"], a["x1"], a["x2"], a["pair_index"],
                            setup="eye-in-hand", units="m", R_cam_rel=a["R_cam_rel"], X_true=a["X_true"])
    for f in ("T_base_gripper", "pairs", "rays1", "rays2", "pair_index", "R_cam_rel", "X_true"):
        assert np.array_equal(getattr(p, f), getattr(q, f)), f
    assert q.path is None and q.sha256 is None
    # load_corr passes a Problem through unchanged.
    assert load_corr(q) is q


def test_from_arrays_validates():
    a = base_arrays()
    with pytest.raises(InputError, match="pair_index") as ei:
        Problem.from_arrays(a["T_base_gripper"], a["pairs"], a["x1"], a["x2"], a["pair_index"][:-1])
    assert ei.value.key == "pair_index"
    assert str(ei.value).startswith("Problem.from_arrays: ")


def test_save_corr_round_trip_and_refuses_bad_arrays(tmp_path):
    a = base_arrays()
    save_corr(tmp_path / "ok.npz", **a)
    p = load_corr(tmp_path / "ok.npz")
    assert p.n_corr == 24
    bad = dict(a)
    bad["pairs"] = bad["pairs"] + 10
    with pytest.raises(InputError, match="'pairs'"):
        save_corr(tmp_path / "bad.npz", **bad)
    assert not (tmp_path / "bad.npz").exists()
    assert [f.name for f in tmp_path.iterdir()] == ["ok.npz"]  # no temporary left over


def test_problem_to_arrays_round_trip(tmp_path):
    p = bbhec.synth.make_problem(seed=4, motions=3, points=5)
    save_corr(tmp_path / "p.npz", **p.to_arrays())
    q = load_corr(tmp_path / "p.npz")
    assert q.input_kind == "rays"
    assert np.allclose(q.rays1, p.rays1, atol=1e-15) and np.array_equal(q.pairs, p.pairs)
    assert np.array_equal(q.X_true, p.X_true)


# --------------------------------------------------------------------------------------
# bad input: each case names its key (and the fault)


def _rot_about(axis, deg):
    axis = np.asarray(axis, float)
    return R_from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis))


def _same_axis_poses(n, axis=(0, 0, 1)):
    """Poses whose consecutive motions all rotate about the same axis (unobservable)."""
    T = []
    for v in range(n):
        T.append(make_T(_rot_about(axis, 30 * v), [0.3 * v, 0.1, -0.2 * v]))
    return np.array(T)


def _mutate(name):
    a = base_arrays()
    N = len(a["x1"])
    if name.startswith("missing:"):
        del a[name.split(":")[1]]
    elif name == "format_version=2":
        a["format_version"] = np.int64(2)
    elif name == "format_version float":
        a["format_version"] = np.float64(1.0)
    elif name == "T shape":
        a["T_base_gripper"] = a["T_base_gripper"][:, :3, :]
    elif name == "T dtype":
        a["T_base_gripper"] = a["T_base_gripper"].astype(str)
    elif name == "T nan":
        a["T_base_gripper"][2, 0, 3] = np.nan
    elif name == "T not orthonormal":
        a["T_base_gripper"][3, :3, :3] *= 1.01
    elif name == "T reflection":
        a["T_base_gripper"][1, :3, 0] *= -1
    elif name == "T last row":
        a["T_base_gripper"][2, 3, 0] = 0.5
    elif name == "T one view":
        a["T_base_gripper"] = a["T_base_gripper"][:1]
    elif name == "pairs shape":
        a["pairs"] = np.column_stack([a["pairs"], a["pairs"][:, :1]])
    elif name == "pairs dtype":
        a["pairs"] = a["pairs"].astype(float)
    elif name == "pairs view out of range":
        a["pairs"][2, 1] = 9
    elif name == "pairs negative view":
        a["pairs"][0, 0] = -1
    elif name == "pairs same view":
        a["pairs"][1] = [2, 2]
    elif name == "x1 shape":
        a["x1"] = np.column_stack([a["x1"], a["x1"]])
    elif name == "x1 1-D":
        a["x1"] = a["x1"][:, 0]
    elif name == "x2 length":
        a["x2"] = a["x2"][:-1]
    elif name == "x1 inf":
        a["x1"][5, 1] = np.inf
    elif name == "x1 dtype":
        a["x1"] = a["x1"] + 0j
    elif name == "zero ray":
        r = np.column_stack([a["x2"], np.ones(N)])
        r[4] = 0.0
        a["x2"] = r
        a["x1"] = np.column_stack([a["x1"], np.ones(N)])
    elif name == "pair_index length":
        a["pair_index"] = a["pair_index"][:-2]
    elif name == "pair_index out of range":
        a["pair_index"][7] = 4
    elif name == "pair_index dtype":
        a["pair_index"] = a["pair_index"].astype(float)
    elif name == "motion without correspondences":
        a["pair_index"][a["pair_index"] == 2] = 1
    elif name == "setup unknown":
        a["setup"] = np.array("eye-on-hand")
    elif name == "setup not a string":
        a["setup"] = np.int64(1)
    elif name == "K shape":
        a["K"] = np.eye(3)[:2]
    elif name == "K last row":
        a["K"] = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0.1, 1]])
    elif name == "K negative focal":
        a["K"] = np.array([[-800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    elif name == "K with rays":
        a["K"] = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
        a["x1"] = np.column_stack([a["x1"], np.ones(N)])
        a["x2"] = np.column_stack([a["x2"], np.ones(N)])
    elif name == "dist without K":
        a["dist"] = np.zeros(5)
    elif name == "dist length":
        a["K"] = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
        a["dist"] = np.zeros(6)
    elif name == "R_cam_rel shape":
        a["R_cam_rel"] = np.tile(np.eye(3), (3, 1, 1))
    elif name == "R_cam_rel not rotation":
        R = np.tile(np.eye(3), (4, 1, 1))
        R[2] = np.diag([1.0, 1.0, -1.0])
        a["R_cam_rel"] = R
    elif name == "X_true not rigid":
        a["X_true"] = a["X_true"].copy()
        a["X_true"][:3, :3] *= 2.0
    elif name == "unobservable same axis":
        a["T_base_gripper"] = _same_axis_poses(5)
    elif name == "unobservable pure translations":
        T = a["T_base_gripper"].copy()
        T[:, :3, :3] = T[0, :3, :3]
        T[3, :3, :3] = _rot_about((1, 0, 0), 30) @ T[0, :3, :3]
        T[4, :3, :3] = T[3, :3, :3]
        a["T_base_gripper"] = T
    else:
        raise KeyError(name)
    return a


BAD = [
    # (case, key named in the message, another fragment of the message)
    ("missing:format_version", "'format_version'", "missing"),
    ("missing:T_base_gripper", "'T_base_gripper'", "missing"),
    ("missing:pairs", "'pairs'", "missing"),
    ("missing:x1", "'x1'", "missing"),
    ("missing:x2", "'x2'", "missing"),
    ("missing:pair_index", "'pair_index'", "missing"),
    ("format_version=2", "'format_version'", "is 2"),
    ("format_version float", "'format_version'", "integer"),
    ("T shape", "'T_base_gripper'", "(V, 4, 4)"),
    ("T dtype", "'T_base_gripper'", "dtype"),
    ("T nan", "'T_base_gripper'", "non-finite"),
    ("T not orthonormal", "'T_base_gripper'", "view 3"),
    ("T reflection", "'T_base_gripper'", "view 1"),
    ("T last row", "'T_base_gripper'", "last row"),
    ("T one view", "'T_base_gripper'", "at least 2 views"),
    ("pairs shape", "'pairs'", "(M, 2)"),
    ("pairs dtype", "'pairs'", "integer"),
    ("pairs view out of range", "'pairs'", "pairs[2]"),
    ("pairs negative view", "'pairs'", "pairs[0]"),
    ("pairs same view", "'pairs'", "itself"),
    ("x1 shape", "'x1'", "(N, 2) or (N, 3)"),
    ("x1 1-D", "'x1'", "shape"),
    ("x2 length", "'x2'", "must match"),
    ("x1 inf", "'x1'", "non-finite"),
    ("x1 dtype", "'x1'", "dtype"),
    ("zero ray", "'x2'", "x2[4] is the zero vector"),
    ("pair_index length", "'pair_index'", "same length"),
    ("pair_index out of range", "'pair_index'", "pair_index[7] = 4"),
    ("pair_index dtype", "'pair_index'", "integer"),
    ("motion without correspondences", "'pair_index'", "motion 2"),
    ("setup unknown", "'setup'", "eye-on-hand"),
    ("setup not a string", "'setup'", "string"),
    ("K shape", "'K'", "(3, 3)"),
    ("K last row", "'K'", "last row"),
    ("K negative focal", "'K'", "positive"),
    ("K with rays", "'K'", "pixel"),
    ("dist without K", "'dist'", "without 'K'"),
    ("dist length", "'dist'", "got 6"),
    ("R_cam_rel shape", "'R_cam_rel'", "(4, 3, 3)"),
    ("R_cam_rel not rotation", "'R_cam_rel'", "R_cam_rel[2]"),
    ("X_true not rigid", "'X_true'", "rigid"),
    ("unobservable same axis", "unobservable", "4 rotating motions"),
    ("unobservable pure translations", "unobservable", "only 1 of 4"),
]


@pytest.mark.parametrize("case,key,fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_input_names_key(tmp_path, case, key, fragment):
    p = write_raw(tmp_path / "bad.npz", _mutate(case))
    with pytest.raises(InputError) as ei:
        load_corr(p)
    msg = str(ei.value)
    assert key in msg, msg
    assert fragment in msg, msg
    assert "\n" not in msg
    assert msg.startswith(str(p) + ": ")
    if key.startswith("'"):
        assert ei.value.key == key.strip("'")


@pytest.mark.parametrize("case,key,fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_input_cli_exit_3_nothing_written(tmp_path, cli, case, key, fragment):
    p = write_raw(tmp_path / "bad.npz", _mutate(case))
    out = tmp_path / "r.json"
    code, stdout, stderr = cli("solve", "--corr", p, "--out", out, "-q")
    assert code == 3
    assert stderr.startswith("bbhec: error: ") and key in stderr and stderr.count("\n") == 1
    assert "Traceback" not in stderr
    assert not out.exists()
    assert sorted(f.name for f in tmp_path.iterdir()) == ["bad.npz"]
    # Default output location: nothing there either.
    code, _, _ = cli("solve", "--corr", p, "-q")
    assert code == 3 and not (tmp_path / "bad.result.json").exists()


def test_missing_keys_listed_together(tmp_path):
    a = base_arrays()
    del a["x1"], a["x2"]
    with pytest.raises(InputError, match=r"missing required keys 'x1', 'x2'"):
        load_corr(write_raw(tmp_path / "c.npz", a))


def test_unobservable_can_be_inspected(tmp_path):
    p = write_raw(tmp_path / "c.npz", _mutate("unobservable same axis"))
    prob = load_corr(p, check_observability=False)
    assert prob.n_motions == 4


def test_pickled_object_key(tmp_path):
    a = base_arrays()
    a["setup"] = np.array({"x": 1}, dtype=object)
    with open(tmp_path / "c.npz", "wb") as f:
        np.savez(f, **a)  # savez pickles object arrays
    with pytest.raises(InputError, match=r"'setup'.*allow_pickle=False"):
        load_corr(tmp_path / "c.npz")


def test_pickled_extra_key_is_ignored_with_warning(tmp_path):
    a = base_arrays()
    a["meta"] = np.array({"x": 1}, dtype=object)
    write_raw(tmp_path / "c.npz", a)
    with pytest.warns(UserWarning, match="meta"):
        prob = load_corr(tmp_path / "c.npz")
    assert "meta" not in prob.extras


def test_not_a_file_or_not_npz(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_corr(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip archive at all")
    with pytest.raises(InputError, match="not a readable .npz"):
        load_corr(tmp_path / "junk.npz")
    np.save(tmp_path / "one.npy", np.zeros(3))
    with pytest.raises(InputError, match="single .npy"):
        load_corr(tmp_path / "one.npy")
    with pytest.raises(InputError, match="directory"):
        load_corr(tmp_path)


def test_float32_and_int32_are_accepted(tmp_path):
    a = base_arrays()
    a["x1"] = a["x1"].astype(np.float32)
    a["pairs"] = a["pairs"].astype(np.int32)
    prob = load_corr(write_raw(tmp_path / "c.npz", a))
    assert prob.rays1.dtype == np.float64 and prob.pairs.dtype == np.int64


def test_pose_tolerance(tmp_path):
    """Poses rounded like robot controllers print them (1e-9) pass; 1e-4 errors do not."""
    a = base_arrays()
    a["T_base_gripper"] = np.round(a["T_base_gripper"], 9)
    load_corr(write_raw(tmp_path / "a.npz", a))
    a["T_base_gripper"][0, 0, 0] += 1e-4
    with pytest.raises(InputError, match=r"T_base_gripper\[0\] \(view 0\)"):
        load_corr(write_raw(tmp_path / "b.npz", a))


# --------------------------------------------------------------------------------------
# pixel input and undistortion


def test_undistort_inverts_distortion_8_coeffs():
    rng = np.random.default_rng(0)
    K = np.array([[900.0, 0.0, 650.0], [0.0, 880.0, 470.0], [0.0, 0.0, 1.0]])
    dist = np.array([-0.3, 0.12, 1e-3, -2e-3, -0.02, 0.01, 0.002, 0.0005])
    xy = rng.uniform(-0.6, 0.6, size=(500, 2))
    uv = normalised_to_pixels(xy, K, dist)
    back, res = undistort_points(uv, K, dist)
    assert np.abs(back - xy).max() < 1e-12
    assert res.max() < 1e-14
    # distortion really is strong here (so the test means something)
    assert np.abs(distort_points(xy, dist) - xy).max() > 0.05


def test_undistort_4_and_5_coefficients_and_none():
    K = np.array([[800.0, 0.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]])
    xy = np.array([[0.1, -0.2], [0.0, 0.0], [-0.4, 0.35]])
    for dist in (np.array([-0.2, 0.05, 1e-3, 2e-3]), np.array([-0.2, 0.05, 1e-3, 2e-3, 0.01]), None):
        back, res = undistort_points(normalised_to_pixels(xy, K, dist), K, dist)
        assert np.abs(back - xy).max() < 1e-13


def test_non_invertible_distortion_is_an_error(tmp_path):
    a = base_arrays()
    K = np.array([[800.0, 0, 640], [0, 800, 480], [0, 0, 1]])
    a["K"] = K
    a["dist"] = np.array([-5.0, 0.0, 0.0, 0.0, 0.0])  # folds over inside the image
    # x (1 - 5 r²) peaks at r = 0.258 with value 0.172: distorted radii beyond have no preimage.
    a["x1"] = normalised_to_pixels(0.15 * a["x1"], K)
    a["x2"] = normalised_to_pixels(0.15 * a["x2"], K)
    assert np.hypot(*((a["x1"] - [640, 480]) / 800).T).max() < 0.15
    a["x1"][0] = [640 + 800 * 0.15, 480 + 800 * 0.15]  # radius 0.21 > 0.172
    with pytest.raises(InputError, match=r"'dist'.*x1\[0\]"):
        load_corr(write_raw(tmp_path / "c.npz", a))


def test_pixel_input_equals_normalised_input(tmp_path):
    a = make_arrays(seed=11, motions=5, points=12, noise_px=0.7, pixels=True)
    assert np.abs(a["x1"] - a["x1_normalised"]).max() > 100  # really pixels
    pix = load_corr(write_raw(tmp_path / "pix.npz", a))
    assert pix.input_kind == "pixels" and pix.dist.size == 5
    b = dict(a)
    b["x1"], b["x2"] = a["x1_normalised"], a["x2_normalised"]
    del b["K"], b["dist"]
    nrm = load_corr(write_raw(tmp_path / "nrm.npz", b))
    assert np.abs(pix.rays1 - nrm.rays1).max() < 1e-12
    assert np.abs(pix.rays2 - nrm.rays2).max() < 1e-12


def test_undistortion_matches_opencv_on_real_views(shared_data):
    """views/*.npz hold OpenCV's undistortPoints output (points_norm) for the raw corners."""
    files = sorted((shared_data / "views").glob("*.npz"))
    assert files
    for f in files:
        v = np.load(f, allow_pickle=False)
        px = v["corners_px"].astype(float).reshape(-1, 2)
        ok = np.isfinite(px).all(axis=1)
        xy, res = undistort_points(px[ok], v["K"], v["dist"])
        ref = v["points_norm"].reshape(-1, 2)[ok]
        assert np.abs(xy - ref).max() < 1e-9, f.name


def test_real_pixel_views_give_the_corr_rays(shared_data, tmp_path):
    """Pixel corners + K + dist through load_corr reproduce the normalised corr.npz rays."""
    name = "koide_calib_a"  # the strongest distortion of the sets
    v = np.load(shared_data / "views" / f"{name}.npz", allow_pickle=False)
    c = np.load(shared_data / f"{name}.npz", allow_pickle=False)
    px, pn = v["corners_px"].astype(float), v["points_norm"]
    x1, x2, idx = [], [], []
    for k, (i, j) in enumerate(c["pairs"]):
        m = np.isfinite(pn[i]).all(1) & np.isfinite(pn[j]).all(1)
        x1.append(px[i][m]), x2.append(px[j][m]), idx.append(np.full(m.sum(), k))
    arrays = {k: c[k] for k in ("format_version", "T_base_gripper", "pairs")}
    arrays.update(x1=np.concatenate(x1), x2=np.concatenate(x2), pair_index=np.concatenate(idx),
                  K=v["K"], dist=v["dist"])
    pix = load_corr(write_raw(tmp_path / "pix.npz", arrays))
    ref = load_corr(shared_data / f"{name}.npz")
    assert pix.n_corr == ref.n_corr
    assert np.abs(pix.rays1 - ref.rays1).max() < 1e-9
    assert np.abs(pix.rays2 - ref.rays2).max() < 1e-9

"""Degenerate input: a hand-eye translation the images cannot fix, and files that are not .npz.

The files here are geometrically consistent (rays of real scene points seen from the cameras
``T_base_gripper @ X``), so what is refused is what a solver could not determine, not a mismatch.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bbhec.errors import InputError
from bbhec.geometry import R_from_rotvec, inv_T, make_T, random_rotation
from bbhec.io import MIN_BASELINE_REL, load_corr, save_corr, translation_observability

X = make_T(R_from_rotvec(np.array([0.3, -0.2, 0.5])), np.array([0.05, -0.1, 0.12]))


def _about_point(axis, angle_deg, point):
    """A gripper motion that rotates about the line through ``point`` along ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    R = R_from_rotvec(math.radians(angle_deg) * axis)
    p = np.asarray(point, float)
    return make_T(R, p - R @ p)


def _arrays(motions, seed=0, n=15):
    """corr.npz arrays of a chain of gripper motions (gripper frame), eye-in-hand, X above."""
    rng = np.random.default_rng(seed)
    T = [make_T(random_rotation(rng), rng.normal(size=3))]
    for B in motions:
        T.append(T[-1] @ B)
    T = np.array(T)
    C = T @ X  # T_base_cam of each view
    pairs = np.array([(k, k + 1) for k in range(len(motions))], dtype=np.int64)
    x1, x2, idx = [], [], []
    for k, (i, j) in enumerate(pairs):
        got = 0
        while got < n:
            d = np.array([*rng.uniform(-0.4, 0.4, 2), 1.0]) * rng.uniform(1.0, 2.5)
            pj = inv_T(C[j]) @ np.append(C[i, :3, :3] @ d + C[i, :3, 3], 1.0)
            if pj[2] < 0.3:
                continue
            x1.append(d[:2] / d[2])
            x2.append(pj[:2] / pj[2])
            idx.append(k)
            got += 1
    return {"format_version": np.int64(1), "T_base_gripper": T, "pairs": pairs,
            "x1": np.array(x1), "x2": np.array(x2), "pair_index": np.array(idx, dtype=np.int64),
            "units": np.array("m")}


Z, XA, YA = [0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]
#: No motion translates the gripper: rotations about the gripper origin only.
ZERO = [_about_point(Z, 30, [0, 0, 0]), _about_point(XA, 25, [0, 0, 0]),
        _about_point([1, 1, 0], 35, [0, 0, 0])]
#: A spherical wrist turned alone: three rotations about lines through one point w != 0.
W = [0.02, -0.01, 0.3]
COMMON = [_about_point(Z, 30, W), _about_point(XA, 25, W), _about_point([0, 1, 1], 35, W)]
#: Two single-joint rotations about skew lines (no translation along either axis).
TWO_LINES = [_about_point(Z, 30, [0.3, 0, 0]), _about_point(XA, 25, [0, 0.2, 0.5])]


def _write(tmp_path, name, motions):
    p = tmp_path / name
    save_corr(p, **_arrays(motions))  # save_corr checks all but observability
    return p


def test_zero_translation_refused(tmp_path):
    p = _write(tmp_path, "zero.npz", ZERO)
    with pytest.raises(InputError, match="'T_base_gripper': translation unobservable: no motion "
                                         "translates the gripper") as ei:
        load_corr(p)
    assert ei.value.key == "T_base_gripper" and "\n" not in str(ei.value)
    prob = load_corr(p, check_observability=False)
    assert np.abs(prob.t_B).max() < 1e-12
    ok, why = translation_observability(prob)
    assert not ok and "scale" in why


@pytest.mark.parametrize("name,motions,fragment", [
    ("zero", ZERO, "no motion translates the gripper"),
    ("common", COMMON, "common point (0.02, -0.01, 0.3) m"),
])
def test_unobservable_translation_exit_3_solve_and_inspect(cli, tmp_path, name, motions, fragment):
    p = _write(tmp_path, f"{name}.npz", motions)
    out = tmp_path / "r.json"
    code, stdout, err = cli("solve", "--corr", p, "--out", out, "-q")
    assert code == 3, err
    assert err.startswith(f"bbhec: error: {p}: 'T_base_gripper': ") and err.count("\n") == 1
    assert fragment in err and "Traceback" not in err
    assert not out.exists() and not (tmp_path / f"{name}.result.json").exists()
    code, stdout, err = cli("inspect", p)
    assert code == 3
    assert "motions 3" in stdout  # the usual table first
    assert err.count("\n") == 1 and "'T_base_gripper': translation unobservable" in err
    assert fragment in err
    assert sorted(f.name for f in tmp_path.iterdir()) == [f"{name}.npz"]


def test_rounding_noise_is_zero_and_a_real_translation_is_not(tmp_path):
    a = _arrays(ZERO)
    reach = np.linalg.norm(a["T_base_gripper"][:, :3, 3], axis=1).max()
    rng = np.random.default_rng(1)
    noisy = dict(a)
    noisy["T_base_gripper"] = a["T_base_gripper"].copy()
    noisy["T_base_gripper"][:, :3, 3] += rng.uniform(-1, 1, (4, 3)) * 0.1 * MIN_BASELINE_REL * reach
    save_corr(tmp_path / "n.npz", **noisy)
    with pytest.raises(InputError, match="translation unobservable"):
        load_corr(tmp_path / "n.npz")
    # One motion that really translates (1 mm) makes the scale observable.
    moved = ZERO[:2] + [make_T(ZERO[2][:3, :3], [0.001, 0.0, 0.0])]
    prob = load_corr(_write(tmp_path, "m.npz", moved))
    assert translation_observability(prob) == (True, "")


def test_pure_translations_do_not_restore_the_scale(tmp_path):
    """tau = t_B whatever t for a pure translation: it fixes R, never t."""
    motions = COMMON + [make_T(np.eye(3), [0.2, 0.1, 0.0])]
    with pytest.raises(InputError, match="common point.*pure translations do not constrain t"):
        load_corr(_write(tmp_path, "p.npz", motions))


def test_two_rotations_about_lines_leave_one_direction(cli, tmp_path, core):
    p = _write(tmp_path, "two.npz", TWO_LINES)
    prob = load_corr(p)  # accepted: R and all but one direction of t are observable
    ok, why = translation_observability(prob)
    assert ok and "unobserved along one direction" in why
    code, out, err = cli("inspect", p)
    assert code == 0, err
    assert f"warning: {why}" in out
    # The reasoning, checked: t slides along the meeting line of the planes (axis line, t)
    # without changing any error (noise-free data: E stays 0), but not across it.
    t = X[:3, 3]
    u = np.cross(np.cross(Z, t - [0.3, 0, 0]), np.cross(XA, t - np.array([0, 0.2, 0.5])))
    u /= np.linalg.norm(u)
    arr = (prob.rays1, prob.rays2, prob.pair_index, prob.R_B, prob.t_B)
    for lam in (0.0, 0.1, -0.3):
        assert np.degrees(core.evaluate(*arr, X[:3, :3], t + lam * u).max()) < 1e-8
    across = np.cross(u, [0.3, 0.4, 0.5])
    assert np.degrees(core.evaluate(*arr, X[:3, :3], t + 0.1 * across).max()) > 0.1


def test_a_third_rotation_about_another_line_fixes_t(tmp_path):
    prob = load_corr(_write(tmp_path, "three.npz", TWO_LINES + [_about_point(YA, 30, [0.4, 0, 0.1])]))
    assert translation_observability(prob) == (True, "")


def test_sample_and_real_sets_are_observable(shared_data):
    for f in sorted(shared_data.glob("*.npz")):
        assert translation_observability(load_corr(f)) == (True, ""), f.name


# -- not an .npz ---------------------------------------------------------------------------
def test_text_file_is_not_an_npz_archive(cli, tmp_path):
    p = tmp_path / "corr.npz"
    p.write_text("# x y\n1 2\n3 4\n")
    with pytest.raises(InputError, match=r"not an \.npz archive: the file starts with b'# x y") as ei:
        load_corr(p)
    assert "pickle" not in str(ei.value)
    out = tmp_path / "r.json"
    code, _, err = cli("solve", "--corr", p, "--out", out)
    assert code == 3 and "not an .npz archive" in err and err.count("\n") == 1
    assert not out.exists()
    code, _, err = cli("inspect", p)
    assert code == 3 and "not an .npz archive" in err
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(InputError, match="not an .npz archive: the file is empty"):
        load_corr(tmp_path / "empty.npz")
    np.save(tmp_path / "one.npy", np.zeros(3))
    with pytest.raises(InputError, match="single .npy"):
        load_corr(tmp_path / "one.npy")

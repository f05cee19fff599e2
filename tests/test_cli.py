"""The CLI: parsing, exit codes, error lines, inspect (no solver needed here)."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from bbhec.commands.solve import default_out
from bbhec.geometry import R_from_rotvec, make_T
from bbhec.synth import make_arrays


def write(path, arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def test_help_and_version(cli):
    code, out, _ = cli("--help")
    assert code == 0 and "solve" in out and "inspect" in out and "evaluate" in out and "synth" in out
    code, out, _ = cli("--version")
    assert code == 0 and out.startswith("bbhec ")
    for sub in ("solve", "synth", "inspect", "evaluate"):
        code, out, _ = cli(sub, "--help")
        assert code == 0 and f"bbhec {sub}" in out


def test_usage_errors_exit_2(cli, tmp_path):
    code, _, err = cli()
    assert code == 2
    code, _, err = cli("frobnicate")
    assert code == 2 and "bbhec: error:" in err
    code, _, err = cli("solve")  # --corr is required
    assert code == 2 and "--corr" in err
    code, _, err = cli("solve", "--corr", "x.npz", "--threads", "many")
    assert code == 2 and "--threads" in err
    code, _, err = cli("solve", "--corr", "x.npz", "-q", "-v")
    assert code == 2


def test_unrecognized_arguments_show_the_commands_usage(cli):
    # A stray argument is reported with the usage of the command typed, not the top level's.
    code, _, err = cli("solve", "--corr", "a.npz", "b.npz")
    assert code == 2 and "usage: bbhec solve" in err
    assert err.strip().splitlines()[-1] == "bbhec: error: unrecognized arguments: b.npz"
    code, _, err = cli("evaluate", "--corr", "a.npz", "--X", "x.json", "--frobnicate")
    assert code == 2 and "usage: bbhec evaluate" in err and "--frobnicate" in err


def test_inspect_takes_corr_as_the_other_commands_do(cli, tmp_path):
    corr = write(tmp_path / "c.npz", make_arrays(seed=1, motions=3, points=4))
    other = write(tmp_path / "d.npz", make_arrays(seed=2, motions=3, points=4))
    code, out_pos, _ = cli("inspect", "--no-uncertainty", corr)
    assert code == 0 and "views" in out_pos
    code, out_opt, _ = cli("inspect", "--no-uncertainty", "--corr", corr)
    assert code == 0 and out_opt == out_pos
    code, _, err = cli("inspect", "--no-uncertainty")
    assert code == 2 and "bbhec inspect CORR.npz" in err
    code, _, err = cli("inspect", "--no-uncertainty", corr, "--corr", other)
    assert code == 2 and "two files" in err


@pytest.mark.parametrize("flag,value,name", [
    ("--tol", "-1", "rel_tol"), ("--abs-tol", "-0.1", "abs_tol"), ("--threads", "-2", "threads"),
    ("--time-limit", "0", "time_limit_s"), ("--node-limit", "0", "node_limit"),
    ("--max-translation", "-3", "max_translation"), ("--seed", "-1", "seed"),
    ("--abs-tol", "nan", "abs_tol"), ("--max-open-cubes", "0", "max_open_cubes"),
    ("--second-order-half-side", "-1", "second_order_half_side"),
    ("--second-order-prefilter", "0", "second_order_prefilter"),
    ("--coarse-half-side", "inf", "coarse_half_side"),
    ("--coarse-max-corr", "0", "coarse_max_correspondences"),
    ("--coarse-first-corr", "0", "coarse_first_correspondences"),
])
def test_bad_option_values_exit_2_nothing_written(cli, tmp_path, flag, value, name):
    corr = write(tmp_path / "c.npz", make_arrays(seed=1, motions=3, points=4))
    out = tmp_path / "r.json"
    code, stdout, err = cli("solve", "--corr", corr, "--out", out, flag, value)
    assert code == 2
    assert err.startswith("bbhec: error: ") and flag in err and name in err
    assert err.count("\n") == 1
    assert not out.exists() and stdout == ""


def test_unwritable_out_is_a_usage_error(cli, tmp_path):
    corr = write(tmp_path / "c.npz", make_arrays(seed=1, motions=3, points=4))
    code, _, err = cli("solve", "--corr", corr, "--out", tmp_path / "missing" / "r.json")
    assert code == 2 and "does not exist" in err
    code, _, err = cli("solve", "--corr", corr, "--out", tmp_path)
    assert code == 2 and "is a directory" in err


def test_missing_input_exit_3(cli, tmp_path):
    code, _, err = cli("solve", "--corr", tmp_path / "nope.npz", "--out", tmp_path / "r.json")
    assert code == 3 and "no such file" in err and not (tmp_path / "r.json").exists()


def test_default_output_path():
    assert str(default_out("data/sample.npz")) == os.path.join("data", "sample.result.json")
    assert default_out("/a/b/run.corr.npz").name == "run.corr.result.json"


def test_error_is_one_line_without_traceback_unless_verbose(tmp_path):
    a = make_arrays(seed=1, motions=3, points=4)
    a["pairs"][0, 1] = 99
    corr = write(tmp_path / "c.npz", a)
    env = {k: v for k, v in os.environ.items()}
    r = subprocess.run([sys.executable, "-m", "bbhec", "inspect", str(corr)], capture_output=True,
                       text=True, env=env)
    assert r.returncode == 3
    assert r.stderr.strip().splitlines() == [r.stderr.strip()]
    assert r.stderr.startswith("bbhec: error: ") and "'pairs'" in r.stderr
    r = subprocess.run([sys.executable, "-m", "bbhec", "-v", "inspect", str(corr)],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 3 and "Traceback" in r.stderr and "'pairs'" in r.stderr
    r = subprocess.run([sys.executable, "-m", "bbhec", "inspect", "-v", str(corr)],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 3 and "Traceback" in r.stderr


def _weak_file(tmp_path):
    """6 motions: strong, strong, weak (2°), pure translation, no motion, near-parallel axis."""
    z, x = np.array([0, 0, 1.0]), np.array([1.0, 0, 0])
    steps = [
        (R_from_rotvec(np.radians(40) * z), [0.2, 0.0, 0.1]),
        (R_from_rotvec(np.radians(35) * x), [0.0, 0.3, 0.0]),
        (R_from_rotvec(np.radians(2) * np.array([0, 1.0, 0])), [0.1, 0.0, 0.0]),
        (np.eye(3), [0.0, 0.0, 0.25]),
        (np.eye(3), [0.0, 0.0, 0.0]),
        (R_from_rotvec(np.radians(30) * (x + np.array([0, 0.02, 0]))), [0.1, 0.1, 0.0]),
    ]
    T = [np.eye(4)]
    for R, t in steps:
        T.append(T[-1] @ make_T(R, t))
    a = make_arrays(seed=2, motions=6, points=5)
    a["T_base_gripper"] = np.array(T)
    return write(tmp_path / "weak.npz", a)


def test_inspect_reports_and_warns(cli, tmp_path):
    code, out, err = cli("inspect", _weak_file(tmp_path))
    assert code == 0, err
    assert "views 7, motions 6, correspondences 30" in out, out
    assert "per motion min 5, median 5, max 5" in out
    assert "X_true" in out  # optional key present
    lines = out.splitlines()
    warn = [l for l in lines if "warning:" in l]
    assert any("motion 2 (2, 3): weak rotation" in l for l in warn), out
    assert any("motion 3 (3, 4): pure translation" in l for l in warn), out
    assert any("motion 4 (4, 5): the robot did not move" in l for l in warn), out
    assert [l.split(": ", 1)[1] for l in warn if "near-parallel" in l] == [
        "motions 1 and 5: near-parallel rotation axes (1.15° apart)"], out
    assert not any("correspondences" in l for l in warn)
    assert not any("motion 0 " in l for l in warn)
    # rotation angle and translation length of each motion are listed
    row0 = next(l for l in lines if l.strip().startswith("0  (0, 1)"))
    assert "40.000" in row0 and "0.223607" in row0


def test_inspect_clean_file_no_warnings(cli, tmp_path):
    corr = write(tmp_path / "c.npz", make_arrays(seed=1, motions=4, points=5))
    code, out, _ = cli("inspect", corr)
    assert code == 0 and "no warnings" in out


def _with_camera_rotations(a):
    """The arrays with R_cam_rel = inv(X) B X of each motion (the truth's camera rotations)."""
    T, X = a["T_base_gripper"], a["X_true"]
    a = dict(a)
    a["R_cam_rel"] = np.stack([(np.linalg.inv(X) @ np.linalg.inv(T[i]) @ T[j] @ X)[:3, :3] for i, j in a["pairs"]])
    return a


def test_inspect_checks_the_camera_rotations_against_the_robot(cli, tmp_path):
    """With R_cam_rel: each motion's rotation angle against the robot's and the rotation-only
    hand-eye fit; poses inverted: the other setup fits (a warning pointing to --conventions);
    R_cam_rel of the wrong motions: most angles disagree (a warning asking about the pairing)."""
    a = _with_camera_rotations(make_arrays(seed=1, motions=6, points=5))
    code, out, err = cli("inspect", write(tmp_path / "ok.npz", a), "--no-uncertainty")
    assert code == 0, err
    assert "rotation angles differ by median " in out and "0 of 6 beyond 2°" in out
    assert "rotation-only hand-eye fit: 6 of 6 motions within 2°" in out and "no warnings" in out
    inv = dict(a, T_base_gripper=np.linalg.inv(a["T_base_gripper"]))
    code, out, err = cli("inspect", write(tmp_path / "inv.npz", inv), "--no-uncertainty")
    assert code == 0, err
    assert "fit no hand-eye rotation as declared, and 6 of 6 motions fit one with the other setup" in out
    assert "--conventions tells the readings of this file apart" in out
    shuffled = dict(a, R_cam_rel=a["R_cam_rel"][[3, 0, 5, 1, 2, 4]])
    code, out, err = cli("inspect", write(tmp_path / "shuffled.npz", shuffled), "--no-uncertainty")
    assert code == 0, err
    assert "motions rotate by another angle than the robot" in out and "is each image paired with its own pose" in out


def test_solve_warns_when_the_camera_rotations_fit_no_hand_eye_rotation(cli, tmp_path, core):
    """A file made with each pose's quaternion read in the wrong order (x y z w as w x y z):
    every motion keeps its rotation angle, no hand-eye rotation fits as declared, and the solve
    says so (beside the convention check, which cannot undo a permuted quaternion)."""
    import json

    from scipy.spatial.transform import Rotation

    a = _with_camera_rotations(make_arrays(seed=1, motions=6, points=20, noise_px=0.3))
    T = a["T_base_gripper"].copy()
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    T[:, :3, :3] = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    corr = write(tmp_path / "q.npz", dict(a, T_base_gripper=T))
    out = tmp_path / "q.json"
    code, stdout, err = cli("solve", "--corr", corr, "--out", out, "--time-limit", "10", "--tol", "0.1", "-q")
    assert code == 0, err
    w = json.loads(out.read_text())["warnings"]
    assert any("the camera rotations fit no hand-eye rotation as declared" in x for x in w), w
    # The right file: no such warning.
    code, _, err = cli("solve", "--corr", write(tmp_path / "ok.npz", a), "--out", tmp_path / "ok.json",
                       "--time-limit", "10", "--tol", "0.1", "-q")
    assert code == 0, err
    assert not any("camera rotations" in x for x in json.loads((tmp_path / "ok.json").read_text()).get("warnings", []))


def test_inspect_unobservable_prints_then_exit_3(cli, tmp_path):
    a = make_arrays(seed=2, motions=3, points=5)
    z = np.array([0, 0, 1.0])
    a["T_base_gripper"] = np.array([make_T(R_from_rotvec(np.radians(25 * v) * z), [0.1 * v, 0, 0])
                                    for v in range(4)])
    code, out, err = cli("inspect", write(tmp_path / "u.npz", a))
    assert code == 3
    assert "motions 3" in out  # the table was printed
    assert "unobservable" in err and "3 rotating motions" in err


def test_evaluate_bad_X_file_exit_3(cli, tmp_path):
    corr = write(tmp_path / "c.npz", make_arrays(seed=1, motions=3, points=4))
    (tmp_path / "X.txt").write_text("1 0 0\n0 1 0\n")
    code, _, err = cli("evaluate", "--corr", corr, "--X", tmp_path / "X.txt")
    assert code == 3 and "'X'" in err and "4x4" in err
    np.save(tmp_path / "X.npy", 2 * np.eye(4))
    code, _, err = cli("evaluate", "--corr", corr, "--X", tmp_path / "X.npy")
    assert code == 3 and "rigid" in err
    (tmp_path / "r.json").write_text('{"no": 1}')
    code, _, err = cli("evaluate", "--corr", corr, "--X", tmp_path / "r.json")
    assert code == 3 and "no key 'X'" in err
    code, _, err = cli("evaluate", "--corr", corr, "--X", tmp_path / "none.npy")
    assert code == 3 and "no such file" in err


def test_python_m_and_console_script_entry_point():
    r = subprocess.run([sys.executable, "-m", "bbhec", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("bbhec ")


def test_inspect_warns_about_few_correspondences_and_unused_views(cli, tmp_path):
    a = make_arrays(seed=1, motions=4, points=6)
    keep = (a["pair_index"] != 1) | (np.arange(len(a["pair_index"])) % 6 < 3)
    for k in ("x1", "x2", "pair_index"):
        a[k] = a[k][keep]
    a["T_base_gripper"] = np.concatenate([a["T_base_gripper"], a["T_base_gripper"][:1]])
    code, out, err = cli("inspect", write(tmp_path / "c.npz", a))
    assert code == 0, err
    assert "warning: motion 1 (1, 2): only 3 correspondences" in out
    assert "warning: views not used by any motion: [5]" in out
    assert "per motion min 3, median 6, max 6" in out


def test_second_order_tighten_flag_both_ways():
    """`--[no-]second-order-tighten` sets the option either way; absent, the core's default."""
    import argparse

    from bbhec.commands.solve import add_parser, options_from_args
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="cmd"))
    for extra, want in (([], None), (["--second-order-tighten"], True),
                        (["--no-second-order-tighten"], False)):
        args = parser.parse_args(["solve", "--corr", "x.npz", *extra])
        assert options_from_args(args).second_order_tighten is want, extra


def test_presolve_is_off_unless_asked():
    """The presolve on a subsample is off by default (the search finds the optimum as fast
    from its own seed); `--presolve` turns it on."""
    import argparse

    from bbhec import Options
    from bbhec.commands.solve import add_parser, options_from_args
    assert Options().presolve is False
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="cmd"))
    for extra, want in (([], False), (["--presolve"], True)):
        args = parser.parse_args(["solve", "--corr", "x.npz", *extra])
        assert options_from_args(args).presolve is want, extra

"""``bbhec export``: every format parses back to the same X (1e-9), the rpy convention (incl.
gimbal lock), units, frames, ``--which``, ``--out`` and the bad inputs (exit 3, nothing written).

The parsers here are written independently of bbhec.export: the tf lines' numbers, URDF and the
MoveIt ROS 1 launch file via xml.etree, the easy_handeye YAML via yaml.safe_load (bbhec's
parse_yaml_subset where PyYAML is absent), the MoveIt ROS 2 launch file via ast; rpy is rebuilt with urdfdom's ``setFromRPY`` quaternion formula.
"""
from __future__ import annotations

import ast
import copy
import json
import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bbhec.api import _solution
from bbhec.export import R_from_rpy, rpy_from_R
from bbhec.geometry import quat_wxyz_from_R, random_rotation, rotvec_from_R
from bbhec.synth import make_problem
from test_solution import raw_result

TOL = 1e-9

try:
    import yaml

    _yaml_load = yaml.safe_load
except ImportError:  # PyYAML is not in the [test] extra (CI installs it): bbhec's own reader
    yaml = None
    from bbhec.match.camera import parse_yaml_subset as _yaml_load


# -- independent readers -----------------------------------------------------------------------
def T_from(xyz, R):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = xyz
    return T


def R_from_xyzw(qx, qy, qz, qw):
    q = np.array([qx, qy, qz, qw], dtype=float)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    return Rotation.from_quat(q).as_matrix()  # scipy's order is x y z w, like ROS


def R_from_urdf_rpy(roll, pitch, yaw):
    """urdfdom's Rotation::setFromRPY (quaternion of qz(yaw) qy(pitch) qx(roll))."""
    phi, the, psi = roll / 2.0, pitch / 2.0, yaw / 2.0
    x = math.sin(phi) * math.cos(the) * math.cos(psi) - math.cos(phi) * math.sin(the) * math.sin(psi)
    y = math.cos(phi) * math.sin(the) * math.cos(psi) + math.sin(phi) * math.cos(the) * math.sin(psi)
    z = math.cos(phi) * math.cos(the) * math.sin(psi) - math.sin(phi) * math.sin(the) * math.cos(psi)
    w = math.cos(phi) * math.cos(the) * math.cos(psi) + math.sin(phi) * math.sin(the) * math.sin(psi)
    return R_from_xyzw(x, y, z, w)


def parse_tf(text):
    """(X, parent, child) from the ROS 2 line and from the ROS 1 line."""
    ros2 = [ln for ln in text.splitlines() if ln.startswith("ros2 run tf2_ros static_transform_publisher ")]
    ros1 = [ln for ln in text.splitlines() if ln.startswith("rosrun tf2_ros static_transform_publisher ")]
    assert len(ros2) == 1 and len(ros1) == 1
    tok = ros2[0].split()[4:]
    assert len(tok) % 2 == 0
    kv = dict(zip(tok[0::2], tok[1::2]))
    assert set(kv) == {"--x", "--y", "--z", "--qx", "--qy", "--qz", "--qw", "--frame-id",
                       "--child-frame-id"}
    X2 = T_from([float(kv[k]) for k in ("--x", "--y", "--z")],
                R_from_xyzw(*(float(kv[k]) for k in ("--qx", "--qy", "--qz", "--qw"))))
    pos = ros1[0].split()[3:]
    assert len(pos) == 9
    X1 = T_from([float(v) for v in pos[:3]], R_from_xyzw(*(float(v) for v in pos[3:7])))
    assert (pos[7], pos[8]) == (kv["--frame-id"], kv["--child-frame-id"])
    return (X2, kv["--frame-id"], kv["--child-frame-id"]), (X1, pos[7], pos[8])


def parse_urdf(text):
    joint = ET.fromstring(text)
    assert joint.tag == "joint" and joint.get("type") == "fixed"
    origin = joint.find("origin")
    xyz = [float(v) for v in origin.get("xyz").split()]
    rpy = [float(v) for v in origin.get("rpy").split()]
    assert len(xyz) == 3 and len(rpy) == 3
    return (T_from(xyz, R_from_urdf_rpy(*rpy)), joint.find("parent").get("link"),
            joint.find("child").get("link"), rpy)


def parse_yaml(text):
    d = _yaml_load(text)
    tr = d["transformation"]
    assert set(tr) == {"x", "y", "z", "qx", "qy", "qz", "qw"}
    assert all(isinstance(v, float) for v in tr.values())
    X = T_from([tr["x"], tr["y"], tr["z"]], R_from_xyzw(tr["qx"], tr["qy"], tr["qz"], tr["qw"]))
    return X, d["parameters"]


def parse_moveit_ros2(text):
    tree = ast.parse(text)
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and any(k.arg == "arguments" for k in n.keywords)]
    assert len(calls) == 1
    kw = {k.arg: k.value for k in calls[0].keywords}
    assert ast.literal_eval(kw["package"]) == "tf2_ros"
    assert ast.literal_eval(kw["executable"]) == "static_transform_publisher"
    args = ast.literal_eval(kw["arguments"])
    kv = dict(zip(args[0::2], args[1::2]))
    X = T_from([float(kv[k]) for k in ("--x", "--y", "--z")],
               R_from_xyzw(*(float(kv[k]) for k in ("--qx", "--qy", "--qz", "--qw"))))
    # The commented-out --roll/--pitch/--yaw alternative.
    commented = re.findall(r'^\s*# "([^"]*)",$', text, flags=re.M)
    ckv = dict(zip(commented[0::2], commented[1::2]))
    rpy = [float(ckv[k]) for k in ("--roll", "--pitch", "--yaw")]
    return X, kv["--frame-id"], kv["--child-frame-id"], rpy


def parse_moveit_ros1(text):
    launch = ET.fromstring(text)
    node = launch.find("node")
    assert node.get("pkg") == "tf2_ros" and node.get("type") == "static_transform_publisher"
    a = node.get("args").split()
    assert len(a) == 9
    return T_from([float(v) for v in a[:3]], R_from_xyzw(*(float(v) for v in a[3:7]))), a[7], a[8]


def close(A, B, tol=TOL):
    return float(np.abs(np.asarray(A) - np.asarray(B)).max()) <= tol


# -- result.json files -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def base_result():
    problem = make_problem(seed=1, motions=4, points=6)
    return _solution(problem, raw_result(problem), "none").to_dict()


@pytest.fixture()
def make_result(tmp_path, base_result):
    def make(X=None, setup="eye-in-hand", units="m", linf_X=None, name="r.json", **extra):
        d = copy.deepcopy(base_result)
        if X is not None:
            X = np.asarray(X, dtype=float)
            d["X"] = X.tolist()
            d["rotation_quat_wxyz"] = quat_wxyz_from_R(X[:3, :3]).tolist()
            d["rotation_axis_angle"] = rotvec_from_R(X[:3, :3]).tolist()
            d["translation"] = X[:3, 3].tolist()
        d["setup"] = setup
        d["units"] = units
        if linf_X is not None:
            d["linf"] = {"X": np.asarray(linf_X).tolist(), "error_deg": 0.01,
                         "lower_bound_deg": 0.009, "gap_deg": 0.001, "status": "optimal"}
        d.update(extra)
        p = tmp_path / name
        p.write_text(json.dumps(d, indent=2))
        return p

    return make


def export_all(cli, path, *opts):
    """{format: parsed (X, parent, child)} for every format (and both MoveIt launch files)."""
    out = {}
    for fmt in ("ros-static-tf", "urdf", "yaml", "moveit"):
        code, text, err = cli("export", path, "--format", fmt, *opts)
        assert code == 0, err
        assert err == ""
        if fmt == "ros-static-tf":
            (X2, p2, c2), (X1, p1, c1) = parse_tf(text)
            out["tf-ros2"], out["tf-ros1"] = (X2, p2, c2), (X1, p1, c1)
        elif fmt == "urdf":
            X, p, c, rpy = parse_urdf(text)
            out["urdf"] = (X, p, c)
            assert close(R_from_rpy(*rpy), X[:3, :3], 1e-15 * 10)
        elif fmt == "yaml":
            X, params = parse_yaml(text)
            eoh = params["eye_on_hand"]
            parent = params["robot_effector_frame"] if eoh else params["robot_base_frame"]
            out["yaml"] = (X, parent, params["tracking_base_frame"])
            out["_yaml_params"] = params
        else:
            X, p, c, rpy = parse_moveit_ros2(text)
            out["moveit-ros2"] = (X, p, c)
            out["moveit-ros2-rpy"] = (T_from(X[:3, 3], R_from_urdf_rpy(*rpy)), p, c)
            code, text, err = cli("export", path, "--format", fmt, "--ros-version", "1", *opts)
            assert code == 0, err
            out["moveit-ros1"] = parse_moveit_ros1(text)
    return out


def assert_all(parsed, X, parent, child):
    for name, value in parsed.items():
        if name.startswith("_"):
            continue
        Xp, p, c = value
        assert close(Xp, X), (name, np.abs(Xp - X).max())
        assert (p, c) == (parent, child), name


def rand_T(rng, R=None, scale=0.3):
    return T_from(rng.uniform(-scale, scale, 3), random_rotation(rng) if R is None else R)


# -- round trips -------------------------------------------------------------------------------
@pytest.mark.parametrize("setup,parent,child", [("eye-in-hand", "tool0", "camera_optical_frame"),
                                                ("eye-to-hand", "base_link", "camera_optical_frame")])
def test_random_rotations_round_trip_every_format(cli, make_result, setup, parent, child):
    rng = np.random.default_rng(13 if setup == "eye-in-hand" else 14)
    for k in range(12):
        X = rand_T(rng)
        path = make_result(X, setup=setup, name=f"r{k}.json")
        parsed = export_all(cli, path)
        assert_all(parsed, X, parent, child)
        params = parsed["_yaml_params"]
        assert params["eye_on_hand"] is (setup == "eye-in-hand")
        assert params["robot_effector_frame" if setup == "eye-in-hand" else "robot_base_frame"] == parent


GIMBAL = [0.0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-3]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_near_gimbal_lock_round_trip(cli, make_result, sign):
    rng = np.random.default_rng(7)
    for k, d in enumerate(GIMBAL):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        R = R_from_urdf_rpy(roll, sign * (math.pi / 2 - d), yaw)
        X = rand_T(rng, R)
        path = make_result(X, setup=("eye-in-hand", "eye-to-hand")[k % 2], name=f"g{k}.json")
        parsed = export_all(cli, path)
        for name, value in parsed.items():
            if not name.startswith("_"):
                assert close(value[0], X), (name, d, np.abs(value[0] - X).max())


def test_rpy_convention():
    """rpy is fixed-axis x-y-z (= Rz(yaw) Ry(pitch) Rx(roll)), as scipy's extrinsic 'xyz' and
    urdfdom's setFromRPY; single-axis rotations give the one angle."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        rpy = rng.uniform([-math.pi, -math.pi / 2, -math.pi], [math.pi, math.pi / 2, math.pi])
        R = R_from_rpy(*rpy)
        assert close(R, Rotation.from_euler("xyz", rpy).as_matrix(), 1e-14)
        assert close(R, R_from_urdf_rpy(*rpy), 1e-14)
        assert close(rpy_from_R(R), rpy, 1e-12)  # unique away from gimbal lock
    for axis, idx in (("x", 0), ("y", 1), ("z", 2)):
        R = Rotation.from_euler(axis, 0.3).as_matrix()
        expect = [0.0, 0.0, 0.0]
        expect[idx] = 0.3
        assert close(rpy_from_R(R), expect, 1e-15 * 10)
    # Order matters: roll first about the fixed x axis, then pitch, then yaw.
    R = R_from_rpy(0.5, 0.0, 0.0) @ R_from_rpy(0.0, 0.0, 0.4)
    assert not close(rpy_from_R(R), [0.5, 0.0, 0.4], 1e-3)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_rpy_at_and_near_gimbal_lock(sign):
    rng = np.random.default_rng(11)
    for d in GIMBAL + [1e-4, 1e-2]:
        for _ in range(20):
            roll, yaw = rng.uniform(-math.pi, math.pi, 2)
            # Built directly (entries keep their relative precision) and through a quaternion
            # (entries carry absolute rounding noise, as a solved X does).
            for R in (R_from_rpy(roll, sign * (math.pi / 2 - d), yaw),
                      R_from_urdf_rpy(roll, sign * (math.pi / 2 - d), yaw)):
                r, p, y = rpy_from_R(R)
                assert -math.pi / 2 <= p <= math.pi / 2
                assert close(R_from_rpy(r, p, y), R, 1e-14), d
                assert abs(p - sign * (math.pi / 2 - d)) < 1e-7  # pitch is well determined
    # At exact gimbal lock only yaw -/+ roll matters; any answer must rebuild R.
    R = R_from_rpy(0.4, sign * math.pi / 2, 0.1)
    assert close(R_from_rpy(*rpy_from_R(R)), R, 1e-15 * 10)


def test_output_states_the_conventions(cli, make_result):
    path = make_result(np.eye(4))
    _, tf, _ = cli("export", path, "--format", "ros-static-tf")
    assert "quaternion order x y z w" in tf and "w x y z" in tf and "metres" in tf
    _, urdf, _ = cli("export", path, "--format", "urdf")
    assert "R = Rz(yaw) Ry(pitch) Rx(roll)" in urdf
    code, helptext, _ = cli("export", "--help")
    assert code == 0
    flat = " ".join(helptext.split())
    assert "x y z w" in flat and "w x y z" in flat and "R = Rz(yaw) Ry(pitch) Rx(roll)" in flat


def test_identity_and_exact_numbers(cli, make_result):
    X = np.eye(4)
    X[:3, 3] = [0.1, -0.25, 1e-05]
    _, tf, _ = cli("export", make_result(X), "--format", "ros-static-tf")
    assert ("--x 0.1 --y -0.25 --z 1e-05 --qx 0.0 --qy 0.0 --qz 0.0 --qw 1.0 --frame-id tool0 "
            "--child-frame-id camera_optical_frame") in tf


@pytest.mark.skipif(yaml is None, reason="PyYAML is not installed")
def test_yaml_reads_back_with_pyyaml(cli, make_result):
    """PyYAML (YAML 1.1) reads 1e-05 as a string: the numbers must be written 1.0e-05."""
    X = np.eye(4)
    X[:3, 3] = [0.1, -0.25, 1e-05]
    _, text, _ = cli("export", make_result(X), "--format", "yaml", "--parent", "true",
                     "--child", "1.5")
    d = yaml.safe_load(text)
    assert d["transformation"]["z"] == 1e-05 and d["transformation"]["qw"] == 1.0
    assert d["parameters"]["robot_effector_frame"] == "true"
    assert d["parameters"]["tracking_base_frame"] == "1.5"


# -- units -------------------------------------------------------------------------------------
@pytest.mark.parametrize("units,scale", [("m", 1.0), ("mm", 1e-3), ("cm", 1e-2),
                                         ("Millimetres", 1e-3), (" meters ", 1.0)])
def test_units_converted_to_metres(cli, make_result, units, scale):
    rng = np.random.default_rng(5)
    X = rand_T(rng, scale=300.0)
    parsed = export_all(cli, make_result(X, units=units))
    Xm = X.copy()
    Xm[:3, 3] *= scale
    assert_all(parsed, Xm, "tool0", "camera_optical_frame")


@pytest.mark.parametrize("units", [None, "inch", "", 5])
def test_unknown_units_refused_unless_scaled(cli, make_result, tmp_path, units):
    X = rand_T(np.random.default_rng(6))
    path = make_result(X, units=units)
    out = tmp_path / "out.urdf"
    code, stdout, err = cli("export", path, "--format", "urdf", "--out", out)
    assert code == 3 and stdout == ""
    assert err.startswith("bbhec: error: ") and err.count("\n") == 1
    assert "'units'" in err and "--units-scale" in err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
    code, text, err = cli("export", path, "--format", "urdf", "--units-scale", "0.0254")
    assert code == 0, err
    Xm = X.copy()
    Xm[:3, 3] *= 0.0254
    assert close(parse_urdf(text)[0], Xm)


def test_units_scale_overrides_and_must_be_positive(cli, make_result):
    X = rand_T(np.random.default_rng(8))
    path = make_result(X, units="mm")
    code, text, _ = cli("export", path, "--format", "yaml", "--units-scale", "1")
    assert code == 0 and close(parse_yaml(text)[0], X)
    for bad in ("0", "-1", "nan", "inf"):
        code, out, err = cli("export", path, "--format", "yaml", "--units-scale", bad)
        assert code == 2 and out == "" and "--units-scale" in err


# -- which X, frames, --out --------------------------------------------------------------------
def test_which_linf(cli, make_result):
    rng = np.random.default_rng(9)
    X, L = rand_T(rng), rand_T(rng)
    path = make_result(X, linf_X=L)
    assert_all(export_all(cli, path), X, "tool0", "camera_optical_frame")
    assert_all(export_all(cli, path, "--which", "linf"), L, "tool0", "camera_optical_frame")
    _, text, _ = cli("export", path, "--format", "urdf", "--which", "linf")
    assert "linf.X" in text
    # No linf block: X is the L-inf optimum itself.
    path = make_result(X, name="plain.json")
    assert_all(export_all(cli, path, "--which", "linf"), X, "tool0", "camera_optical_frame")


def test_frames_from_options(cli, make_result):
    X = rand_T(np.random.default_rng(10))
    path = make_result(X, setup="eye-to-hand")
    parsed = export_all(cli, path, "--parent", "world", "--child", "cam/rgb_optical_frame")
    assert_all(parsed, X, "world", "cam/rgb_optical_frame")
    assert parsed["_yaml_params"]["robot_base_frame"] == "world"
    # Names YAML would read as bools or numbers stay strings.
    parsed = export_all(cli, path, "--parent", "true", "--child", "1.5")
    assert_all(parsed, X, "true", "1.5")
    for bad in ("/base", "-x", "a b", 'a"b', "a<b", ""):
        code, out, err = cli("export", path, "--format", "urdf", "--parent", bad)
        assert code == 2 and out == "" and "--parent" in err
    code, _, err = cli("export", path, "--format", "urdf", "--parent", "cam", "--child", "cam")
    assert code == 2 and "--parent/--child" in err


def test_out_is_written_atomically(cli, make_result, tmp_path):
    X = rand_T(np.random.default_rng(12))
    path = make_result(X)
    for fmt in ("ros-static-tf", "urdf", "yaml", "moveit"):
        _, stdout_text, _ = cli("export", path, "--format", fmt)
        out = tmp_path / f"calib.{fmt}"
        code, msg, err = cli("export", path, "--format", fmt, "--out", out)
        assert code == 0 and err == "" and msg == f"wrote {out} ({fmt})\n"
        assert out.read_text() == stdout_text
    code, msg, _ = cli("export", path, "--format", "urdf", "--out", tmp_path / "q.urdf", "-q")
    assert code == 0 and msg == ""
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    before = path.read_text()
    code, _, err = cli("export", path, "--format", "urdf", "--out", path)
    assert code == 2 and "input" in err and path.read_text() == before
    code, _, err = cli("export", path, "--format", "urdf", "--out", tmp_path / "no" / "x.urdf")
    assert code == 2 and "does not exist" in err


# -- bad input ---------------------------------------------------------------------------------
def _refused(cli, path, tmp_path, *what):
    out = tmp_path / "out" / "x.yaml"
    out.parent.mkdir(exist_ok=True)
    code, stdout, err = cli("export", path, "--format", "yaml", "--out", out)
    assert code == 3, err
    assert stdout == "" and err.startswith("bbhec: error: ") and err.count("\n") == 1
    for w in what:
        assert w in err, (w, err)
    assert list(out.parent.iterdir()) == []
    return err


def test_bad_inputs_exit_3_nothing_written(cli, make_result, base_result, tmp_path):
    X = rand_T(np.random.default_rng(15))
    # Not a bbhec result.json.
    p = tmp_path / "other.json"
    p.write_text(json.dumps({"X": X.tolist()}))
    _refused(cli, p, tmp_path, "other.json", "'format'", "bbhec-result")
    p.write_text(json.dumps({"format": "something-else", "X": X.tolist()}))
    _refused(cli, p, tmp_path, "'format'", "something-else")
    p.write_text("{ not json")
    _refused(cli, p, tmp_path, "invalid JSON")
    p.write_text("[1, 2]")
    _refused(cli, p, tmp_path, "not a bbhec result.json")
    p.write_bytes(b"\xff\xfe\x00binary")
    _refused(cli, p, tmp_path, "not a bbhec result.json")
    _refused(cli, tmp_path / "missing.json", tmp_path, "no such file")
    _refused(cli, tmp_path / "out", tmp_path, "is a directory")
    # A non-rigid X, or not a 4x4, or with nulls (non-finite values in result.json).
    bad = X.copy()
    bad[:3, :3] *= 1.01
    _refused(cli, make_result(bad, name="scaled.json"), tmp_path, "'X'", "not a rigid transform")
    bad = X.copy()
    bad[:3, :3] = bad[:3, :3] @ np.diag([1, 1, -1])
    _refused(cli, make_result(bad, name="mirror.json"), tmp_path, "'X'", "determinant")
    p = make_result(X, name="shape.json")
    d = json.loads(p.read_text())
    d["X"] = d["X"][:2]
    p.write_text(json.dumps(d))
    _refused(cli, p, tmp_path, "'X'", "4x4")
    d["X"] = [[None] * 4] * 4
    p.write_text(json.dumps(d))
    _refused(cli, p, tmp_path, "'X'")
    del d["X"]
    p.write_text(json.dumps(d))
    _refused(cli, p, tmp_path, "'X'", "missing")
    # --which linf with a broken linf block.
    bad = X.copy()
    bad[0, 0] += 0.1
    p = make_result(X, linf_X=bad, name="linf.json")
    out = tmp_path / "out" / "x.urdf"
    code, _, err = cli("export", p, "--format", "urdf", "--which", "linf", "--out", out)
    assert code == 3 and "'linf.X'" in err and err.count("\n") == 1 and not out.exists()
    assert cli("export", p, "--format", "urdf")[0] == 0  # the reported X is fine
    # Unknown setup / format_version.
    _refused(cli, make_result(X, setup="eye-on-head", name="setup.json"), tmp_path, "'setup'")
    _refused(cli, make_result(X, name="fv.json", format_version=2), tmp_path, "'format_version'")


# -- end to end: a real solve ------------------------------------------------------------------
def test_export_of_a_real_solve(cli, core, tmp_path):
    code, _, err = cli("synth", "--out", tmp_path / "c.npz", "--seed", "2", "--motions", "4",
                       "--points", "20", "--noise-px", "0.3")
    assert code == 0, err
    code, _, err = cli("solve", "--corr", tmp_path / "c.npz", "--tol", "0.1", "-q")
    assert code in (0, 4), err
    path = tmp_path / "c.result.json"
    d = json.loads(path.read_text())
    assert d["units"] == "m"
    assert_all(export_all(cli, path), np.array(d["X"]), "tool0", "camera_optical_frame")
    if "linf" in d:
        assert_all(export_all(cli, path, "--which", "linf"), np.array(d["linf"]["X"]), "tool0",
                   "camera_optical_frame")

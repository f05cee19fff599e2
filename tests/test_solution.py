"""Solution / result.json form (built from a core-style dict, so no solver is needed)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import bbhec
from bbhec.api import Options, _solution, as_transform
from bbhec.geometry import R_from_quat_wxyz, quat_wxyz_from_R, random_rotation, rotvec_from_R, R_from_rotvec
from bbhec.solution import RESULT_KEYS, jsonable
from bbhec.synth import make_problem
from result_schema import check_result


def raw_result(problem, status="optimal", lower=None):
    X = problem.X_true
    rng = np.random.default_rng(0)
    errors = rng.uniform(0, 1e-4, size=problem.n_corr)
    errors[[3, 17]] = 2e-4
    return {
        "R": X[:3, :3], "t": X[:3, 3], "error": 2e-4,
        "lower_bound": 1.9e-4 if lower is None else lower, "gap": 1e-5, "tolerance": 2e-7,
        "status": status, "errors": errors, "support": np.array([3, 17], dtype=np.int64),
        "max_translation": 12.5,
        "stats": {"cubes_visited": 1000, "cubes_pruned": 900, "lps": 5000, "cut_rounds": 3,
                  "max_depth": 9, "min_size_cubes": 0, "ub_updates": 4, "wall_time_s": 0.5,
                  "threads": 2},
        "options": {"rel_tol": 1e-3, "abs_tol": 1e-9, "max_translation": 12.5, "time_limit_s": None,
                    "node_limit": None, "threads": 0, "seed": 0, "min_half_side": 1e-9,
                    "lp_margin": 1e-9, "polish": True, "sfm_seed": True},
    }


@pytest.fixture()
def problem():
    return make_problem(seed=1, motions=4, points=6)


def test_to_dict_is_format_md_result(problem, tmp_path):
    sol = _solution(problem, raw_result(problem), "none")
    d = sol.to_dict()
    assert tuple(d) == RESULT_KEYS + ("inlier_threshold_deg", "outliers")
    check_result(d, problem)
    assert d["status"] == "optimal" and sol.optimal
    assert d["support"] == [3, 17]
    assert np.allclose(d["X"], problem.X_true)
    assert math.isclose(d["error_deg"], math.degrees(2e-4))
    assert d["options"]["max_translation"] == 12.5 and d["options"]["prior"] == "none"
    assert d["input"] == {"path": None, "sha256": None, "N": 24, "M": 4}
    assert d["bbhec_version"] == bbhec.__version__
    # per-motion rows
    assert d["per_motion"][0]["pair"] == [0, 1] and d["per_motion"][0]["correspondences"] == 6
    e = np.degrees(raw_result(problem)["errors"])
    assert math.isclose(d["per_motion"][1]["median_error_deg"], float(np.median(e[6:12])))
    # save_json writes strict JSON, atomically
    sol.save_json(tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text()) == json.loads(json.dumps(d))
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_non_finite_values_become_null(problem):
    raw = raw_result(problem, status="cancelled")
    raw["tolerance"] = float("nan")
    raw["stats"]["wall_time_s"] = float("inf")
    sol = _solution(problem, raw, "none")
    text = sol.to_json()  # allow_nan=False inside: must not raise
    d = json.loads(text)
    assert d["stats"]["wall_time_s"] is None and d["status"] == "cancelled" and not sol.optimal


def test_negative_core_bound_is_clamped(problem):
    sol = _solution(problem, raw_result(problem, lower=-1e-9), "none")
    assert sol.lower_bound_rad == 0.0 and math.isclose(sol.gap_rad, 2e-4)


def test_summary_and_repr_name_the_quaternion_order(problem):
    sol = _solution(problem, raw_result(problem), "R_cam_rel")
    s = sol.summary()
    assert "quaternion (w, x, y, z)" in s
    assert "certified lower bound" in s and "gap" in s and "status optimal" in s
    assert "1000 cubes" in s and "time 0.50 s" in s and " m," in s
    q = quat_wxyz_from_R(problem.X_true[:3, :3])
    assert f"{q[0]:.9f}" in s
    r = repr(sol)
    assert r.startswith("Solution(status='optimal'") and "quat_wxyz=(" in r
    assert "motion" in sol.summary(per_motion=True)


def test_right_jacobians_and_skews():
    """``exp([w + dw]×) = exp([w]×) exp([J_r(w) dw]×)`` to second order in ``dw``, for angles
    from 1e-9 (the series) to near π; ``skews`` is the cross product."""
    from bbhec.geometry import R_from_rotvecs, right_jacobians, skews

    rng = np.random.default_rng(11)
    for angle in (1e-9, 1e-5, 1e-3, 0.3, 2.0, 3.1):
        w = rng.normal(size=(8, 3))
        w *= angle / np.linalg.norm(w, axis=1, keepdims=True)
        dw = 1e-6 * rng.normal(size=(8, 3))
        J = right_jacobians(w)
        lhs = R_from_rotvecs(w + dw)
        rhs = R_from_rotvecs(w) @ R_from_rotvecs(np.einsum("nij,nj->ni", J, dw))
        assert np.abs(lhs - rhs).max() < 1e-11, angle
        v = rng.normal(size=(8, 3))
        assert np.allclose(np.einsum("nij,nj->ni", skews(w), v), np.cross(w, v), atol=1e-15)


def test_quaternion_and_rotvec_conversions():
    rng = np.random.default_rng(5)
    for _ in range(200):
        R = random_rotation(rng)
        q = quat_wxyz_from_R(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        assert np.abs(R_from_quat_wxyz(q) - R).max() < 1e-12
        assert np.abs(R_from_rotvec(rotvec_from_R(R)) - R).max() < 1e-10
    # quaternion order: 90° about z is (cos45, 0, 0, sin45)
    Rz = R_from_rotvec([0, 0, np.pi / 2])
    assert np.allclose(quat_wxyz_from_R(Rz), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    # near-π rotations
    for axis in (np.array([1.0, 2.0, -0.5]), np.array([0, 0, 1.0])):
        axis = axis / np.linalg.norm(axis)
        for ang in (np.pi - 1e-9, np.pi - 1e-4, np.pi):
            R = R_from_rotvec(ang * axis)
            assert np.abs(R_from_rotvec(rotvec_from_R(R)) - R).max() < 1e-8


def test_jsonable():
    assert jsonable({"a": np.int64(3), "b": np.array([1.5, np.nan]), "c": (np.bool_(True),)}) == \
        {"a": 3, "b": [1.5, None], "c": [True]}


def test_options_check():
    Options().check()
    Options(rel_tol=0, abs_tol=1e-6).check()
    bad = [dict(rel_tol=-1), dict(abs_tol=-1e-9), dict(rel_tol=0, abs_tol=0), dict(threads=-1),
           dict(threads=1.5), dict(threads=True), dict(seed=-1), dict(time_limit_s=0),
           dict(node_limit=0), dict(max_translation=0), dict(min_half_side=0), dict(lp_margin=-1),
           dict(polish="yes"), dict(rel_tol=float("inf")), dict(abs_tol="1")]
    for kw in bad:
        with pytest.raises(bbhec.InputError) as ei:
            Options(**kw).check()
        key = "abs_tol" if kw == dict(rel_tol=0, abs_tol=0) else next(iter(kw))
        assert ei.value.key == key and f"'{key}'" in str(ei.value)
    with pytest.raises(bbhec.InputError, match="unknown option"):
        Options.from_mapping({"reltol": 1e-3})
    core_opts = Options(max_translation=2, node_limit=10).to_core()
    assert core_opts["max_translation"] == 2.0 and isinstance(core_opts["max_translation"], float)
    assert "time_limit_s" not in core_opts  # None = core default


#: The search-tuning options of Options, a value each that check() rejects, and the core's
#: default that Options documents for it (None there).
TUNING = {
    "max_cut_rounds": (0, 50), "second_order_max_correspondences": (0, 16384),
    "second_order_prefilter": (0, 256), "coarse_max_correspondences": (-1, 256),
    "coarse_first_correspondences": (0, 128),
    "max_open_cubes": (0, 1 << 20), "second_order_half_side": (-0.01, 0.03),
    "coarse_half_side": (float("nan"), 0.03), "second_order_lifted": ("yes", False),
    "second_order_tighten": (1, True),
}


def test_tuning_options_checked_by_name_and_passed_to_the_core():
    for name, (bad_value, _) in TUNING.items():
        assert getattr(Options(), name) is None  # the core's default
        with pytest.raises(bbhec.InputError) as ei:
            Options(**{name: bad_value}).check()
        assert ei.value.key == name and f"'{name}'" in str(ei.value)
    for name in ("max_open_cubes", "second_order_prefilter"):
        with pytest.raises(bbhec.InputError) as ei:
            Options(**{name: 2.5}).check()
        assert ei.value.key == name and "integer" in str(ei.value)
    o = Options(max_open_cubes=np.int64(4096), coarse_half_side=np.float32(0.05),
                second_order_tighten=np.bool_(True), second_order_half_side=0).check()
    core_opts = o.to_core()
    assert core_opts["max_open_cubes"] == 4096 and type(core_opts["max_open_cubes"]) is int
    assert type(core_opts["coarse_half_side"]) is float
    assert core_opts["second_order_tighten"] is True and core_opts["second_order_half_side"] == 0.0
    assert not any(k in Options().to_core() for k in TUNING)


def test_tuning_options_reach_the_core(core):
    """The core resolves each documented default, and takes each option given."""
    problem = make_problem(seed=3, motions=3, points=5)
    fast = dict(rel_tol=0.05, refine=False, inlier_threshold_deg=None, threads=1, node_limit=64,
                presolve=False)
    sol = bbhec.solve(problem, Options(**fast))
    for name, (_, default) in TUNING.items():
        assert sol.options[name] == default, name
    given = dict(max_open_cubes=77, second_order_half_side=0.01, second_order_prefilter=9,
                 coarse_half_side=0.2, coarse_max_correspondences=11, second_order_tighten=False,
                 coarse_first_correspondences=5,
                 max_cut_rounds=40, second_order_lifted=True, second_order_max_correspondences=13)
    sol = bbhec.solve(problem, Options(**fast, **given))
    for name, value in given.items():
        assert sol.options[name] == value, name


def test_as_transform():
    X = np.eye(4)
    assert np.array_equal(as_transform(X[:3]), X)
    with pytest.raises(bbhec.InputError, match="'X'"):
        as_transform(np.eye(3))
    with pytest.raises(bbhec.InputError, match="rigid"):
        as_transform(np.diag([1.0, 1.0, -1.0, 1.0]))


def test_summary_times_every_stage_of_the_solve(problem):
    sol = _solution(problem, raw_result(problem), "none")
    sol.stats.update(search_time_s=0.61, refine_time_s=2.5, presolve_time_s=0.001,
                     total_time_s=3.2)
    line = sol.summary().splitlines()[-1]
    # The whole solve's time, then the stages that took any (the core's search alone is 0.50 s).
    assert line.startswith("  time 3.20 s (search 0.61 s, refinement 2.50 s), 1000 cubes"), line
    assert "presolve" not in line


def test_solve_reports_the_wall_time_of_its_stages():
    pb = make_problem(seed=2, motions=4, points=20, noise_px=0.5)
    sol = bbhec.solve(pb, {"rel_tol": 0.1})
    st = sol.stats
    for k in ("search_time_s", "refine_time_s", "total_time_s"):
        assert st[k] >= 0, k
    assert "board_time_s" not in st and "outlier_time_s" not in st
    assert st["total_time_s"] >= st["search_time_s"] + st["refine_time_s"] - 1e-9
    assert st["search_time_s"] >= st["wall_time_s"] - 1e-3
    json.dumps(sol.to_dict()["stats"])
    # The stages after the search say what they do, to the progress line and the trajectory.
    seen = []
    bbhec.solve(pb, {"rel_tol": 0.1}, progress=seen.append)
    messages = [u["message"] for u in seen if "message" in u]
    assert any(m.startswith("refining X from the L∞ optimum") for m in messages), messages
    assert any("refining X" in m for _, m in sol.trajectory["events"]), sol.trajectory["events"]

"""An independent checker of result.json against FORMAT.md (used by several tests)."""
from __future__ import annotations

import json
import math

import numpy as np

RESULT_KEYS = {
    "format", "format_version", "bbhec_version", "setup", "X", "rotation_quat_wxyz",
    "rotation_axis_angle", "translation", "units", "error_deg", "lower_bound_deg", "gap_deg",
    "status", "per_motion", "support", "stats", "options", "input",
}
STATUSES = {"optimal", "time_limit", "node_limit", "cancelled", "resolution_limit"}
#: Keys of robust and refined solves (FORMAT.md): the first two always, the rest when made.
OPTIONAL_KEYS = {"inlier_threshold_deg", "outliers", "outlier_rounds", "linf", "refined",
                 "uncertainty", "warnings"}


def _check_robust(d: dict, problem) -> None:
    assert "inlier_threshold_deg" in d and "outliers" in d
    thr = d["inlier_threshold_deg"]
    assert thr is None or (_num(thr) and thr > 0)
    out = d["outliers"]
    assert isinstance(out, list) and all(isinstance(i, int) for i in out)
    assert out == sorted(set(out)) and (thr is not None or not out)
    assert not set(out) & set(d["support"])
    assert sum(r["outliers"] for r in d["per_motion"]) == len(out)
    if problem is not None:
        assert all(0 <= i < problem.n_corr for i in out)
    if "linf" in d:
        lf = d["linf"]
        assert set(lf) == {"X", "error_deg", "lower_bound_deg", "gap_deg", "status"}
        assert lf["status"] in STATUSES and lf["status"] == d["status"]
        assert abs(lf["lower_bound_deg"] - d["lower_bound_deg"]) < 1e-12
        assert lf["lower_bound_deg"] <= lf["error_deg"] + 1e-12
    if "refined" in d:
        assert "linf" in d and {"loss", "iterations", "cost"} <= set(d["refined"])
    if "uncertainty" in d:
        u = d["uncertainty"]
        assert len(u["rotation_deg"]) == 3 and len(u["translation"]) == 3
        assert u["weakest"] in ("rotation", "translation")


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _R_from_quat(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _R_from_rotvec(r):
    r = np.asarray(r, float)
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def check_result(d: dict, problem=None) -> None:
    """Assert that ``d`` (a parsed result.json) has every FORMAT.md key with the right types,
    that the forms of X agree, and (with ``problem``) that it describes that problem."""
    # Round trip through strict JSON: no NaN/inf, only JSON types.
    d = json.loads(json.dumps(d, allow_nan=False))
    assert set(d) - OPTIONAL_KEYS == RESULT_KEYS, \
        f"keys differ: extra {set(d) - RESULT_KEYS - OPTIONAL_KEYS}, missing {RESULT_KEYS - set(d)}"
    _check_robust(d, problem)
    assert d["format"] == "bbhec-result"
    assert d["format_version"] == 1 and isinstance(d["format_version"], int)
    assert isinstance(d["bbhec_version"], str) and d["bbhec_version"]
    assert d["setup"] in ("eye-in-hand", "eye-to-hand")
    X = np.array(d["X"], dtype=float)
    assert X.shape == (4, 4)
    assert np.allclose(X[3], [0, 0, 0, 1])
    R, t = X[:3, :3], X[:3, 3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
    q = d["rotation_quat_wxyz"]
    assert len(q) == 4 and all(_num(v) for v in q)
    assert abs(np.linalg.norm(q) - 1) < 1e-9 and q[0] >= 0
    assert np.allclose(_R_from_quat(q), R, atol=1e-9)
    rv = d["rotation_axis_angle"]
    assert len(rv) == 3 and all(_num(v) for v in rv) and np.linalg.norm(rv) <= math.pi + 1e-9
    assert np.allclose(_R_from_rotvec(rv), R, atol=1e-9)
    assert len(d["translation"]) == 3 and np.allclose(d["translation"], t)
    assert d["units"] is None or isinstance(d["units"], str)
    for k in ("error_deg", "lower_bound_deg", "gap_deg"):
        assert _num(d[k]), k
    assert 0 <= d["lower_bound_deg"] <= d["error_deg"] + 1e-12
    assert abs(d["gap_deg"] - (d["error_deg"] - d["lower_bound_deg"])) < 1e-12
    assert d["status"] in STATUSES
    pm = d["per_motion"]
    assert isinstance(pm, list) and pm
    for row in pm:
        assert set(row) == {"pair", "correspondences", "outliers", "max_error_deg", "median_error_deg"}
        assert isinstance(row["outliers"], int) and 0 <= row["outliers"] <= row["correspondences"]
        assert len(row["pair"]) == 2 and all(isinstance(v, int) for v in row["pair"])
        assert isinstance(row["correspondences"], int) and row["correspondences"] > 0
        assert _num(row["max_error_deg"]) and _num(row["median_error_deg"])
        assert 0 <= row["median_error_deg"] <= row["max_error_deg"] <= d["error_deg"] + 1e-9
    assert abs(max(r["max_error_deg"] for r in pm) - d["error_deg"]) < 1e-9
    sup = d["support"]
    assert isinstance(sup, list) and sup and all(isinstance(i, int) for i in sup)
    stats = d["stats"]
    for k in ("cubes_visited", "cubes_pruned", "lps", "max_depth", "wall_time_s", "threads"):
        assert k in stats, f"stats lacks {k}"
        assert _num(stats[k])
    opts = d["options"]
    for k in ("rel_tol", "abs_tol", "max_translation", "threads", "seed"):
        assert k in opts, f"options lacks {k}"
    assert _num(opts["max_translation"]) and opts["max_translation"] > 0
    inp = d["input"]
    assert set(inp) == {"path", "sha256", "N", "M"}
    assert isinstance(inp["N"], int) and isinstance(inp["M"], int)
    assert inp["path"] is None or isinstance(inp["path"], str)
    assert inp["sha256"] is None or (isinstance(inp["sha256"], str) and len(inp["sha256"]) == 64)
    if problem is not None:
        assert inp["N"] == problem.n_corr and inp["M"] == problem.n_motions
        assert inp["sha256"] == problem.sha256
        assert len(pm) == problem.n_motions
        assert [r["pair"] for r in pm] == problem.pairs.tolist()
        assert [r["correspondences"] for r in pm] == problem.corr_counts.tolist()
        assert all(0 <= i < problem.n_corr for i in sup)
        assert d["setup"] == problem.setup
        assert d["units"] == problem.units

"""Which pose convention fits the images?  (``bbhec inspect --conventions``, a warning in solve.)

The most common failure users report is a pose fed the wrong way round: ``T_base_gripper``
holding base -> gripper instead of gripper -> base, or the setup declared eye-in-hand for a
fixed camera (or the reverse).  This module scores the four *readings* of a file, poses as given
or inverted x eye-in-hand / eye-to-hand, by a quick seeded solve of each distinct problem, and
says when another reading fits clearly better than the declared one.

**Only two distinct problems.**  The solver uses the poses ``P = T_base_gripper`` for
eye-in-hand and ``P = inv(T_base_gripper)`` for eye-to-hand (ALGORITHM.md §1,
:attr:`Problem.solver_poses`).  So "poses inverted + eye-in-hand" gives exactly the motions of
"poses as given + eye-to-hand", and "poses inverted + eye-to-hand" those of "poses as given +
eye-in-hand".  Each of the two problems is solved once, and the report says which readings the
images cannot tell apart: their X is the same 4x4 matrix, which means ``T_gripper_cam`` for
eye-in-hand and ``T_base_cam`` for eye-to-hand.  The other problem is the declared one with the
setup flipped (``dataclasses.replace``); its ``X_true`` is dropped (it belongs to the declared
reading), ``R_cam_rel`` is kept (it comes from the images, not the poses).

**The score** of a problem is the upper bound E of a seeded, polished solve with small limits
(``rel_tol`` 0.1, at most :data:`NODE_LIMIT` cubes and ``time_limit_s`` seconds): the answer is
usually excellent within those limits even though the bound is not yet tight.  Its certified
lower bound is reported too when it is above 0.  A problem that fails the observability checks
(:func:`bbhec.io.observability`, :func:`bbhec.io.translation_observability`) is not scored: a
degenerate reading fits "for free" (a free rotation or translation direction) and is no
evidence.

**The decision rule.**  With E_d the declared reading's E and E_o the other problem's:

* another reading fits clearly better (a warning) iff ``E_o <= RATIO * E_d`` (:data:`RATIO` =
  0.5) and ``E_d >= MIN_DECLARED_DEG`` (0.1°);
* the declared reading fits clearly best iff ``E_d <= RATIO * E_o`` and ``E_o >=
  MIN_DECLARED_DEG``;
* otherwise inconclusive: the images do not tell the readings apart (gross outliers dominate
  both L∞ errors, or the motions are too small).  No warning.

Measured with the limits above: a right reading fits at the noise level (0.05° at 0.5 px, 0.2°
at 2 px on synthetic sets; 0.07° on kuka_1, 0.57° on the noisy koide_calib_a) and a wrong one
at 3-10° (0.3-1.4° even for synthetic motions of only 1-6°): a factor 10-100, so a factor 2
never fires on well-calibrated noisy data, and the 0.1° floor (1-3 px at usual focal
lengths) keeps two noise-level fits from being compared at all.  With 5-20% gross outliers the
two L∞ errors are within 10-25% of each other (either way round): inconclusive, silent; solve
with outlier removal first.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Optional, Union

import numpy as np

from .problem import OTHER_SETUP, Problem

__all__ = ["Reading", "ConventionReport", "score_readings", "convention_warning",
           "alternative_problem", "quaternion_order_verdict", "reading_verdict", "rotation_check",
           "ROTATION_CHECK_DEG", "RATIO", "MIN_DECLARED_DEG",
           "NODE_LIMIT", "TIME_LIMIT_S", "REL_TOL"]

#: Another reading "fits clearly better" when its E is at most this fraction of the declared E.
RATIO = 0.5
#: ... and the declared E is at least this (degrees): below it both fits are at noise level.
MIN_DECLARED_DEG = 0.1
#: Limits of each quick solve: relative tolerance, cubes, seconds.
REL_TOL = 0.1
NODE_LIMIT = 5000
TIME_LIMIT_S = 3.0



@dataclass(frozen=True)
class Reading:
    """One reading of the file: the poses as given or inverted, and a setup."""

    #: ``"as given"`` or ``"inverted"``.
    poses: str
    #: ``"eye-in-hand"`` or ``"eye-to-hand"``.
    setup: str
    #: True for the file's own reading (poses as given, its setup).
    declared: bool
    #: 0: the declared reading's motions, 1: the other problem's (readings of one problem
    #: cannot be told apart from images).
    problem: int
    #: E of the quick solve (degrees), or None when not scored (see ``note``).
    error_deg: Optional[float]
    #: Certified lower bound of the quick solve (degrees; 0 when it proved nothing yet).
    lower_bound_deg: Optional[float]
    #: The quick solve's status (``"node_limit"``, ``"optimal"``, ...), or ``"unobservable"``.
    status: str
    #: The fitted X (4x4; T_gripper_cam for eye-in-hand, T_base_cam for eye-to-hand), or None.
    X: Optional[np.ndarray] = None
    #: Why it was not scored (empty when scored).
    note: str = ""

    @property
    def label(self) -> str:
        """``"poses as given, eye-in-hand"`` and the like."""
        return f"poses {self.poses}, {self.setup}"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return {"poses": self.poses, "setup": self.setup, "declared": self.declared,
                "problem": self.problem, "error_deg": _num(self.error_deg),
                "lower_bound_deg": _num(self.lower_bound_deg), "status": self.status,
                "X": None if self.X is None else np.asarray(self.X).tolist(), "note": self.note}


def _num(v: Optional[float]) -> Optional[float]:
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass(frozen=True)
class ConventionReport:
    """The four readings of a problem, scored (see the module docstring for the rule)."""

    #: The four readings: the declared one first, then the one with the same motions, then the
    #: other problem's two (poses inverted with the declared setup first).
    readings: tuple
    #: ``"declared"`` (the declared reading fits clearly best), ``"other"`` (another fits
    #: clearly better: see ``warning``), ``"inconclusive"`` or ``"unscored"``.
    verdict: str
    #: The one-line warning when the verdict is ``"other"``, else None.
    warning: Optional[str]
    #: Wall time of the whole check, seconds.
    wall_s: float
    #: The limits of each quick solve.
    options: dict = field(default_factory=dict)

    @property
    def declared(self) -> Reading:
        """The file's own reading."""
        return self.readings[0]

    @property
    def best(self) -> Reading:
        """The reading with the smallest E (the first of its problem on a tie; the declared one
        when nothing was scored)."""
        scored = [r for r in self.readings if r.error_deg is not None]
        if not scored:
            return self.declared
        return min(scored, key=lambda r: r.error_deg)

    @property
    def indistinguishable(self) -> tuple:
        """The two pairs of reading labels that images alone cannot tell apart."""
        return tuple(tuple(r.label for r in self.readings if r.problem == p) for p in (0, 1))

    def summary(self) -> str:
        """A table of the readings, the indistinguishable pairs, the verdict (and warning)."""
        o = self.options
        lines = [f"conventions (quick seeded solves, rel_tol {o.get('rel_tol')}, at most "
                 f"{o.get('node_limit')} cubes / {o.get('time_limit_s'):g} s per distinct "
                 f"problem; {self.wall_s:.2f} s)",
                 "  reading                        E [deg]     lower bound [deg]"]
        best = self.best
        for k, r in enumerate(self.readings):
            tags = []
            if r.declared:
                tags.append("declared")
            if r is best and r.error_deg is not None:
                tags.append("best")
            if k % 2 == 1:
                tags.append("same motions as the line above")
            if r.note:
                tags.append(r.note)
            e = "-" if r.error_deg is None else f"{r.error_deg:.4g}"
            lb = "-" if not r.lower_bound_deg else f"{r.lower_bound_deg:.4g}"
            lines.append(f"  {r.label:29s}  {e:10s}  {lb:17s}  {', '.join(tags)}".rstrip())
        a, b = self.indistinguishable
        lines.append(f"  images alone cannot tell '{a[0]}' from '{a[1]}', nor '{b[0]}' from "
                     f"'{b[1]}' (the same motions; X is T_gripper_cam for eye-in-hand, T_base_cam "
                     "for eye-to-hand)")
        lines.append("  verdict: " + self._verdict_text())
        if self.warning:
            lines.append(f"  warning: {self.warning}")
        return "\n".join(lines)

    def _verdict_text(self) -> str:
        d, o = self.readings[0], self.readings[2]
        if self.verdict == "declared":
            if o.error_deg is None:
                return f"the declared reading fits ({d.error_deg:.3g}°); the other is {o.note}"
            return (f"the declared reading fits clearly best ({d.error_deg:.3g}° against "
                    f"{o.error_deg:.3g}°)")
        if self.verdict == "other":
            return f"another reading fits clearly better ({o.error_deg:.3g}° against {d.error_deg:.3g}°)"
        if self.verdict == "inconclusive":
            return (f"inconclusive: the readings fit about equally ({d.error_deg:.3g}° declared, "
                    f"{o.error_deg:.3g}° other; not a factor {1 / RATIO:g} apart above "
                    f"{MIN_DECLARED_DEG:g}°): gross outliers or small motions?")
        return "not scored: " + (d.note or "the declared problem is unobservable")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: readings, verdict, warning, declared/best labels, the pairs."""
        return {"readings": [r.to_dict() for r in self.readings], "verdict": self.verdict,
                "warning": self.warning, "declared": self.declared.label,
                "best": self.best.label,
                "indistinguishable": [list(p) for p in self.indistinguishable],
                "rule": {"ratio": RATIO, "min_declared_deg": MIN_DECLARED_DEG},
                "options": dict(self.options), "wall_s": float(self.wall_s)}


# --------------------------------------------------------------------------------------
def alternative_problem(problem: Problem) -> Problem:
    """The other distinct problem: the declared one with the setup flipped (solver poses
    inverted; equivalently, poses inverted with the declared setup).  No checks are run;
    ``X_true`` is dropped."""
    return replace(problem, setup=OTHER_SETUP[problem.setup], X_true=None)


def _unobservable(problem: Problem) -> str:
    """Why the problem is unobservable (rotation or translation), or ``""``."""
    from .io import MIN_AXIS_ANGLE_DEG, observability, translation_observability

    n_rot, spread = observability(problem.R_B)
    if n_rot < 2 or spread <= MIN_AXIS_ANGLE_DEG:
        return "unobservable (rotation axes)"
    ok, _ = translation_observability(problem)
    return "" if ok else "unobservable (translation)"


@dataclass(frozen=True)
class _Score:
    error_deg: float
    lower_bound_deg: float
    status: str
    X: np.ndarray


def _quick_solve(problem: Problem, time_limit_s: float, node_limit: int, threads: int) -> _Score:
    """One quick seeded, polished L∞ solve of the core (no outlier rounds, no refinement: the
    score is the search's upper bound E).  Seeded from ``R_cam_rel`` when present, as
    ``bbhec.api.solve`` does, else by the core itself.  Raises InputError when the core rejects
    the input."""
    from .api import Options, _core_arrays, core
    from .errors import InputError

    c = core()
    arrays = _core_arrays(problem)
    prior = None
    if problem.R_cam_rel is not None:
        try:
            prior = c.seed_rotation(*arrays, np.ascontiguousarray(problem.R_cam_rel, dtype=np.float64))
        except ValueError:
            prior = None
    opts = Options(rel_tol=REL_TOL, node_limit=int(node_limit), time_limit_s=float(time_limit_s),
                   threads=int(threads)).check()
    core_opts = {k: getattr(opts, k) for k in ("rel_tol", "node_limit", "time_limit_s", "threads")}
    try:
        raw = c.solve(*arrays, core_opts,
                      prior_rotation=None if prior is None else np.asarray(prior, dtype=np.float64))
    except ValueError as exc:
        raise InputError(f"solver rejected the input: {exc}") from exc
    X = np.eye(4)
    X[:3, :3] = np.asarray(raw["R"], dtype=np.float64).reshape(3, 3)
    X[:3, 3] = np.asarray(raw["t"], dtype=np.float64).reshape(3)
    return _Score(error_deg=math.degrees(float(raw["error"])),
                  lower_bound_deg=max(0.0, math.degrees(float(raw["lower_bound"]))),
                  status=str(raw["status"]), X=X)


def _labels(setup: str) -> tuple[tuple[str, str], ...]:
    """(poses, setup) of the four readings in report order, for a declared setup."""
    other = OTHER_SETUP[setup]
    return (("as given", setup), ("inverted", other), ("inverted", setup), ("as given", other))


def _fits_better(declared_deg: float, other_deg: float) -> bool:
    return declared_deg >= MIN_DECLARED_DEG and other_deg <= RATIO * declared_deg


def _warning_text(setup: str, declared_deg: float, other_deg: float,
                  declared_lb_deg: float = 0.0) -> str:
    other = OTHER_SETUP[setup]
    fixed = "fixed in the base" if other == "eye-to-hand" else "on the gripper"
    proof = " (certified: no X of the declared reading beats it)" if declared_lb_deg > other_deg else ""
    return (f"pose convention: the images fit 'poses inverted, {setup}' (the same motions as "
            f"'poses as given, {other}') with max error {other_deg:.3g}° against "
            f"{declared_deg:.3g}° for the declared 'poses as given, {setup}'{proof}: either "
            f"T_base_gripper holds base->gripper poses (invert them) or the camera is {fixed} "
            f"(setup '{other}')")


def score_readings(problem: Union[Problem, str], *, time_limit_s: float = TIME_LIMIT_S,
                   node_limit: int = NODE_LIMIT, threads: int = 0) -> ConventionReport:
    """Score the four readings of ``problem`` (a :class:`Problem` or a corr.npz path) by one
    quick seeded solve of each of its two distinct problems (module docstring).

    ``time_limit_s``/``node_limit``: limits of each solve (default 3 s, 5000 cubes; the check
    takes at most about twice the time limit); ``threads``: solver threads (0 = all cores).
    Returns a :class:`ConventionReport`; ``.warning`` is the line :func:`convention_warning`
    would give for the declared E found here.
    """
    from .io import load_corr

    problem = load_corr(problem)
    t0 = time.perf_counter()
    scores = []
    for q in (problem, alternative_problem(problem)):
        why = _unobservable(q)
        if why:
            scores.append((None, None, "unobservable", None, why))
            continue
        s = _quick_solve(q, time_limit_s, node_limit, threads)
        scores.append((s.error_deg, s.lower_bound_deg, s.status, s.X, ""))
    readings = []
    for k, (poses, setup) in enumerate(_labels(problem.setup)):
        e, lb, status, X, note = scores[k // 2]
        readings.append(Reading(poses=poses, setup=setup, declared=(k == 0), problem=k // 2,
                                error_deg=e, lower_bound_deg=lb, status=status,
                                X=None if X is None else np.array(X), note=note))
    (ed, lbd, *_), (eo, *_) = scores
    warning = None
    if ed is None:
        verdict = "unscored"
    elif eo is None:
        verdict = "declared"
    elif _fits_better(ed, eo):
        verdict = "other"
        warning = _warning_text(problem.setup, ed, eo, lbd)
    elif eo >= MIN_DECLARED_DEG and ed <= RATIO * eo:
        verdict = "declared"
    else:
        verdict = "inconclusive"
    options = {"rel_tol": REL_TOL, "node_limit": int(node_limit),
               "time_limit_s": float(time_limit_s), "threads": int(threads)}
    return ConventionReport(readings=tuple(readings), verdict=verdict, warning=warning,
                            wall_s=time.perf_counter() - t0, options=options)


def convention_warning(problem: Union[Problem, str], declared_error_rad: float, *,
                       time_limit_s: float = TIME_LIMIT_S, node_limit: int = NODE_LIMIT,
                       threads: int = 0) -> Optional[str]:
    """A one-line warning when another pose reading fits ``problem`` clearly better than the
    declared one, else None.

    ``declared_error_rad``: the declared reading's L∞ max error E (radians) on this same
    problem: the certified search's upper bound (``Solution.linf.error_rad`` when the solve
    refined X, else ``Solution.error_rad``); after outlier removal pass the inlier problem that
    E was computed on (``problem.select(inliers)``), so both readings see the same data.  When it is below :data:`MIN_DECLARED_DEG` (or not
    finite) no warning is possible and nothing is solved (instant); otherwise the other distinct
    problem gets one quick seeded solve (at most ``time_limit_s`` seconds / ``node_limit``
    cubes, ``threads`` threads) and the warning fires iff its E is at most :data:`RATIO` times
    the declared E.  The warning names the reading that fits and both errors.  Never raises for
    a problem that fails only in the other reading (unobservable, rejected): returns None.
    """
    from .errors import InputError
    from .io import load_corr

    declared_deg = math.degrees(float(declared_error_rad))
    if not (math.isfinite(declared_deg) and declared_deg >= MIN_DECLARED_DEG):
        return None
    problem = load_corr(problem)
    alt = alternative_problem(problem)
    if _unobservable(alt):
        return None
    try:
        s = _quick_solve(alt, time_limit_s, node_limit, threads)
    except InputError:
        return None
    if not _fits_better(declared_deg, s.error_deg):
        return None
    return _warning_text(problem.setup, declared_deg, s.error_deg)


def quaternion_order_verdict(problem: Problem, T_other: np.ndarray, declared_format: str,
                             other_format: str, *, time_limit_s: float = TIME_LIMIT_S,
                             node_limit: int = NODE_LIMIT, threads: int = 0) -> tuple[Optional[str], str]:
    """``(refusal, note)`` for matched poses whose rotations fit a hand-eye rotation only when
    read with the other quaternion order (``T_other``, ``other_format``) or, equivalently for
    rotations, inverted / with the other setup: the 4-cycle of the components that turns one order
    into the other is an orthogonal map of R⁴ of determinant -1, that is an inversion composed with
    fixed rotations on either side, which X and Z absorb.  The translations tell the two apart:
    one quick solve of each (``problem`` as declared with the other setup, which is the motions
    of inverted poses, and ``problem`` with ``T_other``), compared by the rule of the module
    doc.  The refusal names the ``--pose-format``; where the inverted poses fit clearly better,
    or the images cannot tell, a note (``bbhec solve``'s convention check then scores the
    readings of the file)."""
    inv = alternative_problem(problem)
    alt = replace(problem, T_base_gripper=np.asarray(T_other, dtype=np.float64), X_true=None)
    e_inv = _quick_solve(inv, time_limit_s, node_limit, threads).error_deg
    e_alt = _quick_solve(alt, time_limit_s, node_limit, threads).error_deg
    other = OTHER_SETUP[problem.setup]
    if _fits_better(e_inv, e_alt):
        return (f"the poses fit the images when read with --pose-format {other_format}: E {e_alt:.3g}° there, "
                f"against {e_inv:.3g}° read as {declared_format} with the poses inverted (or --setup {other}), the "
                f"only other reading whose rotations fit, and none as declared; pass --pose-format {other_format} "
                "(the quaternion order is never guessed)"), ""
    if _fits_better(e_alt, e_inv):
        return None, (f"the poses fit as {declared_format} inverted (or with --setup {other}): E {e_inv:.3g}° "
                      f"against {e_alt:.3g}° read as {other_format}; bbhec solve's convention check names the "
                      "reading")
    return None, (f"the pairs' rotations fit either with --pose-format {other_format} (E {e_alt:.3g}°) or with the "
                  f"poses inverted / --setup {other} (E {e_inv:.3g}°), not as declared; the images do not tell the two "
                  "apart here: check the pose file's quaternion order and convention")


def reading_verdict(check, arrays, declared_format: str, source: str = "<match>") -> tuple[Optional[str], Optional[str]]:
    """``(refusal, note)`` of a :class:`bbhec.match.checks.ReadingCheck` for the corr arrays a
    match or import is about to write: its own refusal or note, or, where the other quaternion
    order's rotations fit, :func:`quaternion_order_verdict` on those arrays (a note naming both
    readings where the core is not built)."""
    if check.other_format is None:
        return check.refusal, check.note
    from .errors import InputError
    from .io import problem_from_mapping

    try:
        problem = problem_from_mapping(arrays, source, check_observability=False)
        refusal, note = quaternion_order_verdict(problem, check.T_other, declared_format, check.other_format)
    except (ImportError, InputError) as exc:
        return None, (f"the pairs' rotations fit either with --pose-format {check.other_format} or with the poses "
                      f"inverted / the other setup, not as declared (not told apart here: {exc}); check the pose "
                      "file's quaternion order and convention")
    return refusal, note or None


#: Tolerance of the camera-vs-robot rotation checks of :func:`rotation_check` (degrees;
#: ``bbhec match``'s default for natural features).
ROTATION_CHECK_DEG = 2.0


def rotation_check(problem, tol_deg: float = ROTATION_CHECK_DEG) -> tuple[list[str], list[str]]:
    """Lines and warnings comparing the file's camera rotations (``R_cam_rel``) with the
    robot's, as ``bbhec match`` checks its pairs (:mod:`bbhec.match.checks`): each motion's
    rotation angle (equal for AX = XB whatever X is) and the rotation-only hand-eye fit over the
    motions (``bbhec inspect`` prints both, ``bbhec solve`` adds the warnings).  Empty where the
    file has no ``R_cam_rel``."""
    from .match.checks import angle_mismatch_deg, fit_handeye_rotation, pairing_problem

    if problem.R_cam_rel is None:
        return [], []
    R_cam = np.asarray(problem.R_cam_rel, dtype=float)
    R_B = np.asarray(problem.R_B, dtype=float)
    mism = angle_mismatch_deg(R_cam, R_B)
    worst = int(np.argmax(mism))
    lines = [f"camera rotations (R_cam_rel) against the robot's: rotation angles differ by median "
             f"{np.median(mism):.3g}°, max {mism[worst]:.3g}° (motion {worst}); "
             f"{int((mism > tol_deg).sum())} of {len(mism)} beyond {tol_deg:g}°"]
    warnings = []
    ok = mism <= tol_deg
    fit = fit_handeye_rotation(R_cam[ok], R_B[ok], tol_deg) if ok.any() else None
    if fit is not None and fit.R_X is not None:
        lines.append(f"rotation-only hand-eye fit: {int(fit.consistent.sum())} of {int(ok.sum())} motions within "
                     f"{tol_deg:g}° (median residual {fit.extra['median_residual_deg']:.3g}°)")
    elif fit is not None:
        lines.append(f"rotation-only hand-eye fit {fit.note}")
    wrong = pairing_problem(int((~ok).sum()), int(ok.sum()), fit is not None and fit.R_X is not None, "motions")
    if wrong:
        warnings.append(wrong)
    elif fit is not None and fit.R_X is None and "median_residual_deg" in fit.extra:
        other = fit_handeye_rotation(R_cam[ok], _other_setup_rotations(problem)[ok], tol_deg)
        if other.R_X is not None:
            warnings.append(f"the camera rotations fit no hand-eye rotation as declared, and {int(other.consistent.sum())} "
                            f"of {int(ok.sum())} motions fit one with the other setup, whose rotations are also those "
                            "of every pose inverted and of quaternions read in the wrong order when the file was "
                            "made: bbhec inspect --conventions tells the readings of this file apart by their translations")
        else:
            warnings.append("the camera rotations fit no hand-eye rotation, as declared or with the other setup (or "
                            "the poses inverted): are the poses' rotations read as written (a quaternion order, "
                            "degrees or radians)?")
    return lines, warnings


def _other_setup_rotations(problem) -> np.ndarray:
    from .match.checks import robot_rotations

    return robot_rotations(problem.T_base_gripper, problem.pairs, OTHER_SETUP[problem.setup])

"""The Python API: :class:`Options`, :func:`solve` and :func:`evaluate`.

Both functions take a :class:`~bbhec.problem.Problem` or a path to a corr.npz.  They call the
compiled core ``bbhec._core`` (Rust) and wrap its plain dicts in dataclasses.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Callable, Mapping, Optional, Union

import numpy as np

from .errors import InputError
from .geometry import RIGID_TOL, rigid_fault
from .io import load_corr
from .problem import Problem
from .progress import Trajectory
from .solution import Evaluation, InputInfo, LinfOptimum, Solution, per_motion_table

__all__ = ["Options", "solve", "evaluate", "core"]

ProblemLike = Union[Problem, str, "os.PathLike[str]"]

#: Noise models of the refinement (Options.refine_model).
REFINE_MODELS = ("auto", "tracks-view-noise", "tracks", "view-noise", "pose-noise", "plain")

#: Options handled in Python (outlier rounds and refinement), not passed to the core.
PYTHON_ONLY = ("inlier_threshold_deg", "refine", "refine_loss", "refine_model",
               "refine_jackknife_blocks", "presolve",
               "board", "board_robot_noise", "board_intrinsics", "board_robot_rotation",
               "board_jackknife_blocks", "board_scale")
#: The search's tuning options (None: the core's default), by kind: counts (integers >= 1),
#: half-sides of rotation cubes (radians >= 0) and switches.
CORE_COUNTS = ("max_cut_rounds", "second_order_max_correspondences", "second_order_prefilter",
               "coarse_max_correspondences", "coarse_first_correspondences", "max_open_cubes")
CORE_HALF_SIDES = ("second_order_half_side", "coarse_half_side")
CORE_FLAGS = ("second_order_lifted", "second_order_tighten")
#: Values of Options.board.
BOARD_MODES = ("auto", "off")


def core():
    """The compiled extension ``bbhec._core``; a clear ImportError when it is not built."""
    try:
        from . import _core  # type: ignore[attr-defined]
    except ImportError as exc:
        raise ImportError(
            "bbhec._core (the compiled Rust extension) is not available: install the package "
            "with `pip install .` (or `maturin develop --release` for development)"
            f" [{exc}]") from exc
    return _core


def _version() -> str:
    from . import __version__

    return __version__


@dataclass
class Options:
    """Solver options (the keys of ``bbhec._core.solve``).  Angles are radians.

    ``None`` means "let the core choose" (the resolved value is reported in
    ``Solution.options``).
    """

    #: Relative optimality tolerance: stop when the gap is below ``rel_tol * upper bound``
    #: (or below ``abs_tol``).  Dimensionless, default 1e-3.
    rel_tol: float = 1e-3
    #: Absolute optimality tolerance on the max error, radians, default 1e-9.
    abs_tol: float = 1e-9
    #: Bound t_max on |t|_∞ of the hand-eye translation, robot units; the certificate holds
    #: for |t|_∞ <= t_max.  Default None: 10 x the largest robot translation of any motion.
    max_translation: Optional[float] = None
    #: Wall-clock limit of the presolve, outlier rounds and search, seconds; None (default) = no
    #: limit (status "time_limit" when hit).  At the stop the cubes left open are bounded one by
    #: one for at most a tenth of it more (at most 5 s), and the refinement runs after it.
    time_limit_s: Optional[float] = None
    #: Limit on the number of cubes visited; None (default) = no limit (status "node_limit").
    node_limit: Optional[int] = None
    #: Worker threads; 0 (default) = all cores.
    threads: int = 0
    #: Seed of the randomised parts (LP ordering); any integer >= 0, default 0.
    seed: int = 0
    #: Smallest half-side of a rotation cube, radians, default 1e-9; cubes that reach it while
    #: still feasible are reported and lower the certified bound.
    min_half_side: float = 1e-9
    #: LP infeasibility margin, relative to the largest robot translation, default 1e-9.
    lp_margin: float = 1e-9
    #: Polish the incumbent rotation locally (derivative-free) to improve the upper bound early.
    #: Default True.
    polish: bool = True
    #: Without a prior, estimate relative camera rotations from the rays to seed the upper
    #: bound (ALGORITHM.md §5).  Default True.
    sfm_seed: bool = True
    #: Most cutting-plane rounds per feasibility test before a cube is kept as feasible (an
    #: integer >= 1).  None (default): the core's, 50.
    max_cut_rounds: Optional[int] = None
    #: Kept cubes of at most this half-side, radians, also get the second-order cube test
    #: (README "Performance"); 0 turns it off (the plain search of ALGORITHM.md §3-§4).
    #: None (default): the core's, 0.03 rad.
    second_order_half_side: Optional[float] = None
    #: Where the second-order test keeps a cube, test it again with the products of rotation
    #: and translation as shared LP unknowns (fewer cubes, more time per cube).  None
    #: (default): the core's, False.
    second_order_lifted: Optional[bool] = None
    #: Most correspondences (a count >= 1) one second-order test uses: on larger problems those
    #: nearest to cutting the cube's witness.  None (default): the core's, 16384.
    second_order_max_correspondences: Optional[int] = None
    #: On problems of more correspondences than this (a count >= 1), a second-order test first
    #: runs over this many, and the full test only where that keeps the cube.  None
    #: (default): the core's, 256.
    second_order_prefilter: Optional[int] = None
    #: Where the second-order test keeps a cube whose translation box is wide, tighten the
    #: box over the test's own rows (six small LPs a pass), test again and hand the box to the
    #: cube's children.  None (default): the core's, True.
    second_order_tighten: Optional[bool] = None
    #: Cubes of more than this half-side, radians, get the first-order test over a fixed
    #: subset of at most ``coarse_max_correspondences`` correspondences on large problems.
    #: None (default): the core's, 0.03 rad.
    coarse_half_side: Optional[float] = None
    #: Most correspondences (a count >= 1) of that coarse test; problems of no more than 3
    #: times this many are tested in full at every level; on larger ones every cube gets it
    #: first, the full test only where it keeps the cube.  None (default): the core's, 256.
    coarse_max_correspondences: Optional[int] = None
    #: Most correspondences (a count >= 1) of a smaller subset tested first on problems of
    #: more than this many: before the coarse one on problems of more than 3 times
    #: ``coarse_max_correspondences``, before the full test on the others (at least
    #: ``coarse_max_correspondences``: off).  None
    #: (default): the core's, 128.
    coarse_first_correspondences: Optional[int] = None
    #: Most open cubes (a count >= 1) before the search takes the newest children first
    #: (depth-first), which bounds its memory (about 216 bytes per open cube, at most twice
    #: that with spare capacity).  None (default): the core's, 1048576 (under 0.5 GB).
    max_open_cubes: Optional[int] = None
    #: Inlier threshold on the exact angular error, **degrees** (:mod:`bbhec.robust`):
    #: correspondences are removed, in rounds each proven to remove an outlier, until the rest
    #: fit within it; the certified L∞ optimum is then over those.  ``"file"`` (default): the
    #: input's ``inlier_threshold_deg`` when it has one, else none.  ``None`` or ``"none"``:
    #: pure L∞ over every correspondence.
    inlier_threshold_deg: Union[float, str, None] = "file"
    #: Refine the certified L∞ optimum by robust least squares over the inliers
    #: (:mod:`bbhec.refine`) and report the refined X (the L∞ optimum stays in
    #: ``Solution.linf``).  Default True.
    refine: bool = True
    #: Large problems (more than 1500 correspondences) are first solved on a subsample and
    #: refined, to seed the full search (``api._presolve``).  Default False: the search now
    #: finds the optimum from its own seed as fast, and the presolve only added its time
    #: (measured, 2 cores, presolve on -> off, same X to the bit: kuka_1 3.3 -> 1.6 s without
    #: refinement, kuka_1 less every fifth motion 2.6 -> 1.5 s, koide_calib_a 1.9 -> 0.7 s, the
    #: unshared kuka_2 search 10.6 s either way after a 4.6 s presolve, natural features of
    #: koide's calib_b 7.3 -> 5.5 s; it was made for a search that stayed at its seed's error
    #: for 40 s on the second of these).
    presolve: bool = False
    #: The refinement's noise model.  ``"auto"`` (default): the plain fit or the view-noise
    #: model, whichever predicts held-out motions better in a 5-fold cross-validation over the
    #: motions, where the observations form tracks the tracks-view-noise model in place of the
    #: view-noise one (:mod:`bbhec.refine.select`).  ``"tracks-view-noise"``: bundle adjustment
    #: of X, the scene points and each view's robot-pose error under estimated priors
    #: (:mod:`bbhec.refine.tracksnoise`).  ``"tracks"``: bundle adjustment of X and the
    #: scene points over every view that sees them, robot poses exact
    #: (:mod:`bbhec.refine.tracks`: the more accurate X where the poses are exact, not on a
    #: noisy robot; never chosen by auto).  ``"view-noise"``: after the plain fit, each view's
    #: robot pose gets a correction under a prior whose scales are estimated from the data
    #: (:mod:`bbhec.refine.viewnoise`).  ``"pose-noise"``: a correction per motion instead
    #: (:mod:`bbhec.refine.posenoise`).  ``"plain"``: the robot poses as exact.
    refine_model: str = "auto"
    #: The refinement's robust loss (scipy names: linear, huber, soft_l1, cauchy, arctan).
    #: Default None: "huber" after outlier removal, "cauchy" when no threshold removed anything.
    refine_loss: Optional[str] = None
    #: The tracks-view-noise refinement: blocks of consecutive views of the jackknife that
    #: sizes the stated 1-sigma where neighbouring views share the robot's errors (default 6;
    #: :mod:`bbhec.refine.jackknife`); 0: the model's covariance alone.
    refine_jackknife_blocks: int = 6
    #: With board keys in the input (``board_points``, ``board_uv``): ``"auto"`` (default) also
    #: runs the target-based solve (:mod:`bbhec.target`: PnP, a convex relaxation, bundle
    #: adjustment) and reports its X as ``X``, the certified 2D-2D optimum in ``linf``;
    #: ``"off"``: the 2D-2D answer only.  Needs OpenCV (the ``[vision]`` extra).
    board: str = "auto"
    #: Target-based solve: model each robot pose's error (6 dof per view, sigmas estimated from
    #: the data).  Default True; False treats the robot poses as exact.
    board_robot_noise: bool = True
    #: Target-based solve: the intrinsics fx, fy, cx, cy: ``"auto"`` (default) refined only
    #: when a likelihood-ratio test rejects the given ones; ``"fixed"``; ``"free"``.
    board_intrinsics: str = "auto"
    #: Target-based solve: the robot's rotation error ``"anisotropic"`` (default: a 3x3
    #: covariance about the gripper axes, estimated where the views resolve the robot's
    #: errors) or ``"isotropic"`` (one sigma for the three axes).
    board_robot_rotation: str = "anisotropic"
    #: Target-based solve: blocks of consecutive views of the jackknife that sizes the stated
    #: 1-sigma where neighbouring views share the robot's errors (default 6;
    #: :mod:`bbhec.target.jackknife`); 0: the bundle adjustment's covariance alone.
    board_jackknife_blocks: int = 6
    #: Target-based solve: the board's scale against the robot's translations
    #: (:mod:`bbhec.target.scale`): ``"auto"`` (default) the posterior mean under a prior of a
    #: printed board's size (the robot's scale where its translations clearly show the board
    #: off; estimated outright where grossly wrong), with a warning where it is off;
    #: ``"fixed"`` (as given); ``"free"`` (estimated).
    board_scale: str = "auto"

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> "Options":
        """Options from a dict, with a clear InputError for an unknown key."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise InputError(f"unknown option(s) {', '.join(map(repr, unknown))}; known: "
                             f"{', '.join(sorted(names))}", key=unknown[0])
        return cls(**dict(values))

    def check(self) -> "Options":
        """Raise :class:`InputError` (naming the option) for a bad value; returns self."""

        def bad(name: str, why: str) -> InputError:
            return InputError(f"option '{name}': {why}, got {getattr(self, name)!r}", key=name)

        def real(name: str, allow_none: bool = False) -> Optional[float]:
            v = getattr(self, name)
            if v is None and allow_none:
                return None
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise bad(name, "must be a number")
            v = float(v)
            if not math.isfinite(v):
                raise bad(name, "must be finite")
            return v

        def integer(name: str, allow_none: bool = False) -> Optional[int]:
            v = getattr(self, name)
            if v is None and allow_none:
                return None
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise bad(name, "must be an integer")
            return int(v)

        rel = real("rel_tol")
        if rel < 0:
            raise bad("rel_tol", "must be >= 0")
        ab = real("abs_tol")
        if ab < 0:
            raise bad("abs_tol", "must be >= 0 (radians)")
        if rel == 0 and ab == 0:
            raise bad("abs_tol", "and rel_tol are both 0: the search could never stop; give a "
                                 "positive tolerance")
        mt = real("max_translation", allow_none=True)
        if mt is not None and mt <= 0:
            raise bad("max_translation", "must be > 0 (robot units)")
        tl = real("time_limit_s", allow_none=True)
        if tl is not None and tl <= 0:
            raise bad("time_limit_s", "must be > 0 seconds")
        nl = integer("node_limit", allow_none=True)
        if nl is not None and nl < 1:
            raise bad("node_limit", "must be >= 1")
        th = integer("threads")
        if th < 0:
            raise bad("threads", "must be >= 0 (0 = all cores)")
        sd = integer("seed")
        if not (0 <= sd < 2**64):
            raise bad("seed", "must be in 0 .. 2**64 - 1")
        mh = real("min_half_side")
        if mh <= 0:
            raise bad("min_half_side", "must be > 0 (radians)")
        lm = real("lp_margin")
        if lm < 0:
            raise bad("lp_margin", "must be >= 0")
        for name in ("polish", "sfm_seed", "refine", "presolve", "board_robot_noise"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise bad(name, "must be True or False")
        for name in CORE_COUNTS:
            v = integer(name, allow_none=True)
            if v is not None and not (1 <= v < 2**63):
                raise bad(name, "must be an integer >= 1")
        for name in CORE_HALF_SIDES:
            v = real(name, allow_none=True)
            if v is not None and v < 0:
                raise bad(name, "must be >= 0 (radians)")
        for name in CORE_FLAGS:
            v = getattr(self, name)
            if v is not None and not isinstance(v, (bool, np.bool_)):
                raise bad(name, "must be True, False or None")
        thr = self.inlier_threshold_deg
        if isinstance(thr, str):
            if thr not in ("file", "none"):
                raise bad("inlier_threshold_deg", "must be an angle in degrees, 'file' or 'none'")
        elif thr is not None:
            v = real("inlier_threshold_deg")
            if not (0.0 < v < 90.0):
                raise bad("inlier_threshold_deg", "must be an angle in (0, 90) degrees")
        if self.refine_model not in REFINE_MODELS:
            raise bad("refine_model", f"must be one of {', '.join(REFINE_MODELS)}")
        if self.refine_loss is not None:
            from .refine import LOSSES

            if self.refine_loss not in LOSSES:
                raise bad("refine_loss", f"must be one of {', '.join(LOSSES)}")
        if self.board not in BOARD_MODES:
            raise bad("board", f"must be one of {', '.join(BOARD_MODES)}")
        from .target import INTRINSICS, ROBOT_ROTATION

        if self.board_intrinsics not in INTRINSICS:
            raise bad("board_intrinsics", f"must be one of {', '.join(INTRINSICS)}")
        if self.board_robot_rotation not in ROBOT_ROTATION:
            raise bad("board_robot_rotation", f"must be one of {', '.join(ROBOT_ROTATION)}")
        from .target import SCALE_MODES

        if self.board_scale not in SCALE_MODES:
            raise bad("board_scale", f"must be one of {', '.join(SCALE_MODES)}")
        for name in ("board_jackknife_blocks", "refine_jackknife_blocks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise bad(name, "must be an integer >= 0 (0: no jackknife)")
        return self

    def threshold_rad(self, problem: Problem) -> Optional[float]:
        """The inlier threshold this solve uses for ``problem``, radians (None: pure L∞)."""
        thr = self.inlier_threshold_deg
        if thr == "file":
            thr = problem.inlier_threshold_deg
        if thr is None or thr == "none":
            return None
        return math.radians(float(thr))

    def to_core(self) -> dict[str, Any]:
        """The options dict for ``_core.solve`` (None values left out: the core's default)."""
        out: dict[str, Any] = {}
        for k, v in asdict(self).items():
            if v is None or k in PYTHON_ONLY:
                continue
            if isinstance(v, np.generic):
                v = v.item()
            if k in ("rel_tol", "abs_tol", "max_translation", "time_limit_s", "min_half_side",
                     "lp_margin") + CORE_HALF_SIDES:
                v = float(v)
            elif k in ("node_limit", "threads", "seed") + CORE_COUNTS:
                v = int(v)
            elif k in ("polish", "sfm_seed") + CORE_FLAGS:
                v = bool(v)
            out[k] = v
        return out


def _core_arrays(problem: Problem) -> tuple[np.ndarray, ...]:
    return (
        np.ascontiguousarray(problem.rays1, dtype=np.float64),
        np.ascontiguousarray(problem.rays2, dtype=np.float64),
        np.ascontiguousarray(problem.pair_index, dtype=np.int64),
        np.ascontiguousarray(problem.R_B, dtype=np.float64),
        np.ascontiguousarray(problem.t_B, dtype=np.float64),
    )


def _as_options(options: Union[None, Options, Mapping[str, Any]]) -> Options:
    if options is None:
        return Options()
    if isinstance(options, Options):
        return options
    if isinstance(options, Mapping):
        return Options.from_mapping(options)
    raise InputError(f"options must be a bbhec.Options or a dict, got {type(options).__name__}",
                     key="options")


def _prior(problem: Problem, c, prior_rotation, use_R_cam_rel: bool):
    """(prior rotation or None, its label for Solution.options)."""
    if prior_rotation is not None:
        prior = np.asarray(prior_rotation, dtype=np.float64)
        if prior.shape != (3, 3) or not np.all(np.isfinite(prior)):
            raise InputError(f"prior_rotation must be a finite (3, 3) rotation, got shape "
                             f"{prior.shape}", key="prior_rotation")
        T = np.eye(4)
        T[:3, :3] = prior
        fault = rigid_fault(T, RIGID_TOL)
        if fault:
            raise InputError(f"prior_rotation is not a rotation: {fault}", key="prior_rotation")
        return prior, "prior_rotation"
    if use_R_cam_rel and problem.R_cam_rel is not None:
        try:
            prior = c.seed_rotation(*_core_arrays(problem),
                                    np.ascontiguousarray(problem.R_cam_rel, dtype=np.float64))
        except ValueError as exc:
            raise InputError(f"R_cam_rel: the rotation seed rejected the input: {exc}",
                             key="R_cam_rel") from exc
        if prior is not None:
            return np.asarray(prior, dtype=np.float64), "R_cam_rel"
    return None, "none"


#: Problems with more correspondences than this are first solved on a subsample (see
#: :func:`_presolve`); below it the search seeds itself well enough.
PRESOLVE_MIN_N = 1500
#: Correspondences per motion in the presolve's subsample.
PRESOLVE_PER_MOTION = 16
#: The presolve's time: this fraction of the time limit, at most PRESOLVE_MAX_S seconds.
PRESOLVE_FRACTION = 0.25
PRESOLVE_MAX_S = 10.0


def _presolve(problem: Problem, c, core_opts: Mapping[str, Any], prior, seed: int):
    """A start for a large problem: the L∞ search on a random subsample of
    ``PRESOLVE_PER_MOTION`` correspondences per motion (a few hundred in all, so the search
    gets deep within seconds), then the robust refinement of its answer on *all*
    correspondences.  Measured on kuka_1 without every fifth motion (11,4k correspondences):
    the direct search stayed at its seed's E = 1.13° for 40 s; the subsample reached 0.059° in
    10 s, and the full search seeded from its refinement started at 0.062°.  Returns (rotation,
    a description) or (None, None) when the problem is small.  The certificate is unaffected:
    the prior only seeds the upper bound."""
    from .refine import refine

    if problem.n_corr <= PRESOLVE_MIN_N:
        return None, None
    rng = np.random.default_rng(seed)
    idx = np.concatenate([
        rng.choice(np.flatnonzero(problem.pair_index == k),
                   min(PRESOLVE_PER_MOTION, int(np.sum(problem.pair_index == k))), replace=False)
        for k in range(problem.n_motions)])
    small = problem.select(corr=np.sort(idx))
    limit = core_opts.get("time_limit_s")
    budget = PRESOLVE_MAX_S if limit is None else min(PRESOLVE_MAX_S, PRESOLVE_FRACTION * limit)
    opts = dict(core_opts, time_limit_s=budget, rel_tol=max(0.05, core_opts.get("rel_tol", 0.0)))
    opts.pop("target_error", None)
    try:
        raw = c.solve(*_core_arrays(small), opts, prior_rotation=prior)
    except ValueError:
        return None, None  # the subsample alone is not observable: no presolve
    ref = refine(problem, _X_of(raw), loss="cauchy")
    return (np.ascontiguousarray(ref.X[:3, :3]),
            f"presolve on {small.n_corr} of {problem.n_corr} correspondences "
            f"({float(raw['stats']['wall_time_s']):.1f} s, E {math.degrees(float(raw['error'])):.4g}°"
            f" on them), refined on all")


def _X_of(raw: Mapping[str, Any]) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = np.asarray(raw["R"], dtype=np.float64).reshape(3, 3)
    X[:3, 3] = np.asarray(raw["t"], dtype=np.float64).reshape(3)
    return X


def _errors(c, problem: Problem, X: np.ndarray) -> np.ndarray:
    return np.asarray(c.evaluate(*_core_arrays(problem), np.ascontiguousarray(X[:3, :3]),
                                 np.ascontiguousarray(X[:3, 3])), dtype=np.float64).reshape(-1)


def solve(
    problem: ProblemLike,
    options: Union[None, Options, Mapping[str, Any]] = None,
    progress: Optional[Callable[[dict], None]] = None,
    *,
    prior_rotation: Optional[np.ndarray] = None,
    use_R_cam_rel: bool = True,
) -> Solution:
    """Hand-eye calibration: outlier rounds (with an inlier threshold), the globally optimal
    L∞ solve (ALGORITHM.md §4) with a certified bound, then a robust least-squares refinement.

    ``problem``: a :class:`Problem` or the path of a corr.npz.  ``options``: :class:`Options`
    or a dict of its fields.  ``progress``: called about 5 times a second with a dict
    ``{upper_bound, lower_bound, gap, cubes_visited, cubes_pruned, frontier, depth,
    elapsed_s}`` (radians), and once per outlier round with ``{message}``; see
    :mod:`bbhec.progress`.  The upper bound is seeded with ``prior_rotation`` when given, else
    (``use_R_cam_rel``) with the rotation-only estimate from the file's ``R_cam_rel`` when
    present, else the core seeds itself.  Ctrl-C returns the best answer so far with status
    "cancelled".

    With an inlier threshold (``Options.inlier_threshold_deg``, or the file's
    ``inlier_threshold_deg``) the correspondences that cannot all be inliers are removed first
    (:mod:`bbhec.robust`; ``Solution.outliers``), and the certificate is over the rest.  With
    ``Options.refine`` (default) the reported ``X`` is the refinement's and ``Solution.linf``
    keeps the certified optimum; ``lower_bound_rad`` is the certificate, valid for every X.
    """
    from .refine import refine, refine_pose_noise, refine_view_noise, uncertainty
    # (The least motions of the robot-noise models.)
    from .refine.posenoise import MIN_MOTIONS as POSE_NOISE_MIN_MOTIONS
    from .robust import finish_removal, remove_outliers

    problem = load_corr(problem)
    opts = _as_options(options).check()
    c = core()
    prior, prior_label = _prior(problem, c, prior_rotation, use_R_cam_rel)
    thr = opts.threshold_rad(problem)
    core_opts = opts.to_core()
    started = time.perf_counter()
    trajectory = Trajectory(progress, start=started)  # U and L against time: stats.trajectory
    progress = trajectory
    stages: dict[str, float] = {}     # wall seconds per stage: Solution.stats *_time_s
    mark = [started]

    def stage(name: str) -> None:
        now = time.perf_counter()
        stages[name] = now - mark[0]
        mark[0] = now

    if prior_rotation is None and opts.presolve:
        pre, how = _presolve(problem, c, core_opts, prior, opts.seed)
        if pre is not None:
            prior, prior_label = pre, f"{how} (seeded from {prior_label})"
        stage("presolve_time_s")
    inliers = np.ones(problem.n_corr, dtype=bool)
    removal = None
    if thr is not None:
        # One translation box for every round and the final search, so all proofs agree.
        scale = float(np.max(np.linalg.norm(problem.t_B, axis=1)))
        t_max = float(opts.max_translation) if opts.max_translation is not None else 10.0 * scale
        core_opts["max_translation"] = t_max

        def round_progress(u: dict) -> None:
            if progress is not None:
                progress({"message": f"outlier round {u['round']}: removed {u['removed']}"
                                     f"{' (proven)' if u['proven'] else ' (not proven)'}, "
                                     f"{u['kept']} kept"})

        removal = remove_outliers(problem, thr, t_max=t_max, threads=opts.threads,
                                  seed=opts.seed, prior=prior, progress=round_progress)
        inliers = removal.inliers.copy()
        prior = np.ascontiguousarray(removal.X_fit[:3, :3])
        stage("outlier_time_s")

    def certified(mask: np.ndarray, prior_R) -> Mapping[str, Any]:
        sub = problem if mask.all() else problem.select(corr=mask)
        if opts.time_limit_s is not None:
            # The time limit covers the whole solve: what the presolve and the outlier rounds
            # used is taken off the search (which keeps at least a tenth of it).
            spent = time.perf_counter() - started
            core_opts["time_limit_s"] = max(0.1 * float(opts.time_limit_s),
                                            float(opts.time_limit_s) - spent)
        trajectory.new_search()
        try:
            out = c.solve(*_core_arrays(sub), core_opts, prior_rotation=prior_R,
                          progress=trajectory.callback())
        except ValueError as exc:
            raise InputError(f"solver rejected the input: {exc}") from exc
        trajectory.add(out["error"], max(0.0, float(out["lower_bound"])))
        return out

    raw = certified(inliers, prior)
    if removal is not None:
        raw = finish_removal(problem, removal, raw, certified, lambda X: _errors(c, problem, X))
        inliers = removal.inliers.copy()
    stage("search_time_s")
    linf_X = _X_of(raw)
    linf = LinfOptimum(X=linf_X, error_rad=float(raw["error"]),
                       lower_bound_rad=max(0.0, float(raw["lower_bound"])),
                       status=str(raw["status"]), tolerance_rad=float(raw["tolerance"]))
    X = linf_X
    refinement = None
    loss, f_scale = "linear", 1.0
    if opts.refine:
        loss = opts.refine_loss or ("huber" if thr is not None else "cauchy")
        progress({"message": f"refining X from the L∞ optimum ({loss} loss)"})
        refinement = refine(problem, linf_X, inliers, loss=loss)
        f_scale = refinement.f_scale_rad
        n_motions = np.unique(problem.pair_index[inliers]).size
        model = opts.refine_model
        full_fit = None       # the robot-noise fit on all inliers, where auto already made it
        if model == "auto" and n_motions >= POSE_NOISE_MIN_MOTIONS:
            from .refine.select import (MIN_MOTIONS, choose_model, robot_noise_candidate,
                                        unresolved_choice)

            name, fit = robot_noise_candidate(problem, inliers)
            if n_motions >= MIN_MOTIONS:
                # Fitted first: it is the answer whenever the choice keeps it (the usual case),
                # and where it resolves none of the robot's errors the choice is moot.
                progress({"message": f"refining X with the {name} model"})
                full_fit = fit(problem, refinement.X, inliers)
            if full_fit is not None and set(full_fit.unresolved) == {"rotation", "translation"}:
                refinement.model_choice = unresolved_choice(name)
            else:
                progress({"message": "choosing the noise model (cross-validation over the "
                                     "views)"})
                refinement.model_choice = choose_model(problem, refinement.X, inliers,
                                                       loss=loss, threads=opts.threads,
                                                       base=refinement)
            model = refinement.model_choice.chosen
            if model != name:
                full_fit = None
        if model == "tracks":
            from .refine.tracks import refine_tracks

            progress({"message": "refining X with the tracks model"})
            refinement.tracks = refine_tracks(problem, refinement.X, inliers)
            refinement.X = refinement.tracks.X
        if (model in ("pose-noise", "view-noise", "tracks-view-noise")
                and n_motions >= POSE_NOISE_MIN_MOTIONS):
            from .refine.tracksnoise import refine_tracks_view_noise

            fit = {"pose-noise": refine_pose_noise, "view-noise": refine_view_noise,
                   "tracks-view-noise": refine_tracks_view_noise}[model]
            if full_fit is None:
                progress({"message": f"refining X with the {model} model"})
                full_fit = fit(problem, refinement.X, inliers)
            refinement.pose_noise = full_fit
            refinement.X = refinement.pose_noise.X
            if model == "tracks-view-noise" and opts.refine_jackknife_blocks > 0:
                from .refine.jackknife import tracks_jackknife
                from .refine.select import fold_workers

                progress({"message": "sizing the 1-sigma by a block jackknife over the views"})
                refinement.jackknife = tracks_jackknife(
                    problem, full_fit, inliers, n_blocks=opts.refine_jackknife_blocks,
                    workers=fold_workers(opts.threads, int(inliers.sum())))
        from .geometry import transform_difference
        from .refine.lsq import implausible

        # What the summary says the refinement moved: every stage together.
        refinement.moved_rotation_deg, refinement.moved_translation = transform_difference(linf_X, refinement.X)
        refinement.rejected = implausible(refinement.X, float(raw.get("max_translation", math.inf)),
                                          problem.units)
        X = linf_X if refinement.rejected else refinement.X
        stage("refine_time_s")
    board, board_note = None, None
    if problem.has_board and opts.board != "off":
        progress({"message": "target-based solve from the board"})
        board, board_note = _board(problem, opts, X)
        stage("board_time_s")
    if board is not None:
        X = board.X
    errors = _errors(c, problem, X)
    if board is not None:
        from .refine.uncertainty import from_covariance

        unc = from_covariance(board.covariance_X,
                              scale=float(np.max(np.linalg.norm(problem.t_B, axis=1))),
                              units=problem.units, method=board.uncertainty_method)
        unc.n_used, unc.n_motions = board.bundle.n_points, len(board.bundle.views)
    else:
        cov, method = None, None
        if refinement is not None and refinement.rejected:
            pass                                          # the L∞ X: the plain model's
        elif refinement is not None and refinement.pose_noise is not None:
            cov = refinement.pose_noise.covariance_X      # the model's own, where it has one
            jk = refinement.jackknife
            if cov is not None and jk is not None:        # sized by its block jackknife
                from .jackknife import inflate
                from .refine.uncertainty import MODEL_COVARIANCE_METHOD

                cov = inflate(cov, jk.k_rotation, jk.k_translation)
                method = jk.describe(MODEL_COVARIANCE_METHOD)
        elif refinement is not None and getattr(refinement, "tracks", None) is not None:
            cov = refinement.tracks.covariance_X
        unc = uncertainty(problem, X, inliers, loss=loss, f_scale=f_scale, covariance=cov,
                          method=method)
    keep_linf = refinement is not None or removal is not None or board is not None
    sol = _solution(problem, raw, prior_label, X=X, errors=errors, inliers=inliers,
                    threshold=thr, removal=removal, linf=linf if keep_linf else None,
                    refinement=refinement, unc=unc)
    rejected = (f"the refined X is not reported ({refinement.rejected}); X is the certified L∞ optimum",) \
        if refinement is not None and refinement.rejected else ()
    warnings = (tuple(sol.warnings) + rejected + _box_warning(linf_X, sol.max_translation, problem.units)
                + ((board_note,) if board_note else ())
                + (tuple(board.warnings(problem.units)) if board is not None else ()))
    sol.options["board"] = opts.board if board is not None else "off"
    sol.stats.update({k: float(v) for k, v in stages.items()},
                     total_time_s=float(time.perf_counter() - started))
    return replace(sol, trajectory=trajectory.to_dict(), board=board, warnings=warnings)


def solve_translation(problem: ProblemLike, R: np.ndarray,
                      options: Union[None, Options, Mapping[str, Any]] = None) -> Solution:
    """X = (R, t*) for a given rotation ``R`` (3x3, T_gripper_cam's; T_base_cam's eye-to-hand):
    t* minimises the L∞ error for that R (Heller, Havlena & Pajdla, CVPR 2011;
    :func:`bbhec.baselines.heller.linf_translation`), certified over t at this R.

    ``lower_bound_rad`` of the result is 0 (no bound over every X was computed); the bound over
    t at R is in ``stats["translation_lower_bound_deg"]`` and the warnings say so.
    ``bbhec solve --rotation R.txt``."""
    from .baselines import heller

    problem = load_corr(problem)
    opts = _as_options(options).check()
    R = np.asarray(R, dtype=np.float64)
    if R.shape == (4, 4):
        R = R[:3, :3]
    if R.shape != (3, 3) or rigid_fault(np.block([[R, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])):
        raise InputError(f"rotation: expected a 3x3 rotation matrix (or a 4x4 transform), got "
                         f"shape {R.shape}" if R.shape != (3, 3) else
                         "rotation: the 3x3 matrix is not a rotation (RᵀR ≠ I or det ≠ 1)",
                         key="rotation")
    ok, why = heller.available()
    if not ok:
        raise InputError(f"rotation: the L∞ translation needs clarabel: {why}", key="rotation")
    started = time.perf_counter()
    tol = max(float(opts.rel_tol), 1e-9)
    res = heller.linf_translation(problem, R, tol=tol, abs_tol=float(opts.abs_tol),
                                  t_max=opts.max_translation)
    X = res.X
    c = core()
    errors = _errors(c, problem, X)
    raw = {"error": float(errors.max()), "lower_bound": 0.0, "status": "optimal",
           "tolerance": tol * float(errors.max()), "max_translation": float(res.t_max),
           "options": {"rel_tol": float(opts.rel_tol), "abs_tol": float(opts.abs_tol)},
           "stats": {"wall_time_s": time.perf_counter() - started, "socps": int(res.socps),
                     "translation_lower_bound_deg": math.degrees(res.lower_bound_rad),
                     "active_correspondences": int(res.active)}}
    sol = _solution(problem, raw, "given rotation", X=X, errors=errors)
    sol.options["rotation"] = "given"
    note = (f"the rotation was given: t is L∞-optimal for it (Heller et al. 2011; certified "
            f"over t at this R: no t does better than {math.degrees(res.lower_bound_rad):.6g} "
            "deg); lower_bound_deg is 0 because no bound over every X was computed")
    return replace(sol, warnings=sol.warnings + (note,))


def _board(problem: Problem, opts: Options, X_2d2d: np.ndarray):
    """(TargetSolution or None, a warning or None): the target-based solve when the input has a
    board and ``opts.board`` is "auto"."""
    if opts.board == "off" or not problem.has_board:
        return None, None
    from .target import TargetError, TargetOptions, solve_target

    try:
        return solve_target(problem, TargetOptions(robot_noise=opts.board_robot_noise,
                                                   intrinsics=opts.board_intrinsics,
                                                   robot_rotation=opts.board_robot_rotation,
                                                   jackknife_blocks=opts.board_jackknife_blocks,
                                                   scale=opts.board_scale),
                            X_start=X_2d2d), None
    except TargetError as exc:
        return None, f"board keys present but the target-based solve did not run: {exc}; X is the 2D-2D answer"


#: The L∞ optimum's translation is reported as on the search box's boundary when |t|∞ is
#: within this fraction of the box's half-side.
BOX_EDGE = 0.99


def _box_warning(X: np.ndarray, t_max: float, units: str) -> tuple:
    """A warning when the L∞ optimum's translation sits on the boundary of the search box
    ``|t|∞ <= t_max``: the certificate holds within the box only, and an optimum on its edge
    says the correspondences do not bound the translation (a better X may lie outside)."""
    t = float(np.max(np.abs(np.asarray(X, float)[:3, 3])))
    if not (math.isfinite(t_max) and t_max > 0 and t >= BOX_EDGE * t_max):
        return ()
    return (f"the L∞ optimum's translation lies on the search box's boundary (|t|∞ = {t:.4g} of {t_max:.4g} {units}): "
            "the correspondences do not bound the translation, and an X outside the box may fit better "
            "(--max-translation widens the box; motions that translate the gripper more bound it)",)


def _solution(problem: Problem, raw: Mapping[str, Any], prior_label: str, *,
              X: Optional[np.ndarray] = None, errors: Optional[np.ndarray] = None,
              inliers: Optional[np.ndarray] = None, threshold: Optional[float] = None,
              removal=None, linf: Optional[LinfOptimum] = None, refinement=None,
              unc=None) -> Solution:
    """The Solution of a core answer ``raw``; the keyword arguments (default: the core's X and
    errors, every correspondence an inlier, no refinement) carry what Python added."""
    if X is None:
        X = _X_of(raw)
    if errors is None:
        errors = np.asarray(raw["errors"], dtype=np.float64).reshape(-1)
    if inliers is None:
        inliers = np.ones(errors.shape[0], dtype=bool)
    error = float(errors[inliers].max())
    # E >= 0 always, so max(0, L) is as certified as L itself; L holds for every X.
    lower = min(max(0.0, float(raw["lower_bound"])), error)
    options = dict(raw.get("options", {}))
    max_t = float(raw.get("max_translation", options.get("max_translation", float("nan"))))
    options["max_translation"] = max_t
    options["prior"] = prior_label
    options["inlier_threshold_deg"] = None if threshold is None else math.degrees(threshold)
    options["refine"] = refinement is not None
    options["refine_loss"] = None if refinement is None else refinement.loss
    support = np.flatnonzero(inliers & (errors >= error - max(1e-9 * error, 1e-12)))
    return Solution(
        X=X,
        error_rad=error,
        lower_bound_rad=lower,
        gap_rad=max(0.0, error - lower),
        tolerance_rad=float(raw.get("tolerance", float("nan"))),
        status=str(raw["status"]),
        errors_rad=errors,
        support=support.astype(np.int64),
        per_motion=per_motion_table(problem.pairs, problem.pair_index, errors, inliers),
        max_translation=max_t,
        stats=dict(raw.get("stats", {})),
        options=options,
        setup=problem.setup,
        units=problem.units,
        input=InputInfo(path=problem.path, sha256=problem.sha256, N=problem.n_corr, M=problem.n_motions),
        bbhec_version=_version(),
        inlier_threshold_rad=threshold,
        outliers=np.flatnonzero(~inliers).astype(np.int64),
        outlier_removal=removal,
        linf=linf,
        refinement=refinement,
        uncertainty=unc,
        warnings=tuple(unc.warnings) if unc is not None else (),
    )


def as_transform(X: Any, key: str = "X") -> np.ndarray:
    """A validated (4, 4) rigid transform from an array-like (4x4 or 3x4) or a Solution."""
    if isinstance(X, (Solution, Evaluation)):
        X = X.X
    try:
        arr = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"'{key}': cannot be read as a 4x4 matrix ({exc})", key=key)
    if arr.shape == (3, 4):
        arr = np.vstack([arr, [0.0, 0.0, 0.0, 1.0]])
    if arr.shape != (4, 4):
        raise InputError(f"'{key}': must be a 4x4 (or 3x4) transform, got shape {arr.shape}", key=key)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"'{key}': contains non-finite values", key=key)
    fault = rigid_fault(arr, RIGID_TOL)
    if fault:
        raise InputError(f"'{key}': is not a rigid transform: {fault}", key=key)
    return arr


def evaluate(problem: ProblemLike, X: Any) -> Evaluation:
    """Score a hand-eye transform X (4x4, or a Solution) on a problem: the exact error of every
    correspondence (ALGORITHM.md §2), its max E(X) and a per-motion table.  Use it to compare
    another tool's answer with bbhec's."""
    problem = load_corr(problem)
    T = as_transform(X)
    c = core()
    try:
        errors = c.evaluate(*_core_arrays(problem), np.ascontiguousarray(T[:3, :3]),
                            np.ascontiguousarray(T[:3, 3]))
    except ValueError as exc:
        raise InputError(f"evaluation rejected the input: {exc}") from exc
    errors = np.asarray(errors, dtype=np.float64).reshape(-1)
    emax = float(errors.max())
    support = np.flatnonzero(errors >= emax - 1e-12).astype(np.int64)
    return Evaluation(X=T, errors_rad=errors,
                      per_motion=per_motion_table(problem.pairs, problem.pair_index, errors),
                      support=support)

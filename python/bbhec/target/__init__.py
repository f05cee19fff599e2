"""Target-based hand-eye calibration: X and Z from a calibration board (issue 11).

With the board keys of corr.npz (``board_points``, ``board_uv``; :mod:`bbhec.board`) each view
sees points of known geometry, which gives what 2D-2D correspondences cannot: the board's pose
in every camera, hence metric scale and each view's absolute pose.  :func:`solve_target` runs

1. **PnP** in every view that sees the board (OpenCV ``solvePnP``; :mod:`bbhec.baselines.opencv`);
2. **a global start without a guess**: the hand-eye / robot-world equation ``G_v Z = X C_v`` as
   a QCQP over SO(3)², relaxed to a small SDP and solved by Clarabel, with its certificate
   (:mod:`bbhec.target.relaxation`);
3. **bundle adjustment** of X and Z on the pixel reprojection with a robust loss, each robot
   pose's error a 6-dof unknown with a prior, every sigma estimated from the data, and the
   intrinsics refined where a likelihood-ratio test rejects the given ones
   (:mod:`bbhec.target.bundle`);
4. **a block jackknife** of X over runs of consecutive views, which sizes the stated 1-sigma
   where the robot's errors are shared by neighbouring views (:mod:`bbhec.target.jackknife`);
5. **the board's scale checked against the robot's translations** (a wrong square size moves
   X's translation and is otherwise silent): estimated, reported, corrected where grossly
   wrong, followed where the robot's translations clearly show the board off its size (a
   prior of a printed board's tolerance), and warned about where off
   (:mod:`bbhec.target.scale`).

Frames: eye-in-hand ``X = T_gripper_cam``, ``Z = T_base_board``; eye-to-hand ``X = T_base_cam``,
``Z = T_gripper_board`` (FORMAT.md).  :func:`bbhec.solve` runs this when the input has board
keys and reports the target-based X as ``X``, the certified 2D-2D optimum beside it.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from ..geometry import inv_T, quat_wxyz_from_R
from .bundle import (INTRINSICS, LOSSES, ROBOT_ROTATION, BundleOptions, BundleResult,
                     bundle_adjust, rotation_whitening)
from .jackknife import JACKKNIFE_BLOCKS, JackknifeResult, block_jackknife, inflate
from .relaxation import RelaxationResult, solve_relaxation
from . import scale as board_scale

__all__ = ["TargetOptions", "TargetSolution", "solve_target", "TargetError", "INTRINSICS",
           "ROBOT_ROTATION", "SCALE_MODES", "board_scale_check",
           "pose_outlier_threshold", "pose_statistics",
           "LOSSES"]


#: How the board's scale is treated (:attr:`TargetOptions.scale`, :mod:`bbhec.target.scale`).
SCALE_MODES = board_scale.MODES


class TargetError(RuntimeError):
    """The target-based solve could not run on this input (the reason is the message)."""


@dataclass
class TargetOptions:
    """Options of :func:`solve_target` (the ``board_*`` fields of :class:`bbhec.Options`)."""

    #: Model each robot pose's error (a 6-dof unknown per view with estimated sigmas).
    #: Default True; False treats the robot poses as exact.
    robot_noise: bool = True
    #: ``"auto"`` (default): fx, fy, cx, cy are refined only when a likelihood-ratio test
    #: rejects the given ones (:mod:`bbhec.target.bundle`); ``"fixed"``: as given; ``"free"``:
    #: always refined.
    intrinsics: str = "auto"
    #: Robust loss of the bundle adjustment (``"soft_l1"`` default; linear, huber, cauchy).
    loss: str = "soft_l1"
    #: The robot's rotation error: ``"anisotropic"`` (default; a 3x3 covariance about the
    #: gripper axes, estimated) or ``"isotropic"`` (:mod:`bbhec.target.bundle`).
    robot_rotation: str = "anisotropic"
    #: Blocks of consecutive views of the jackknife that sizes the stated 1-sigma
    #: (:mod:`bbhec.target.jackknife`; default 6); 0: the bundle adjustment's covariance alone.
    jackknife_blocks: int = JACKKNIFE_BLOCKS
    #: The board's scale (:mod:`bbhec.target.scale`): ``"auto"`` (default) the posterior mean
    #: under a prior on the given size (exact with probability 0.8, else off by N(0, 0.5 %²);
    #: estimated outright where grossly wrong), with a warning where it is off; ``"fixed"`` as
    #: given (estimates reported); ``"free"`` always estimated.
    scale: str = "auto"

    def bundle_options(self) -> BundleOptions:
        return BundleOptions(robot_noise=self.robot_noise, intrinsics=self.intrinsics,
                             loss=self.loss, robot_rotation=self.robot_rotation)

    def check(self) -> "TargetOptions":
        self.bundle_options().check()
        if isinstance(self.jackknife_blocks, bool) or not isinstance(self.jackknife_blocks, int) \
                or self.jackknife_blocks < 0:
            raise ValueError("jackknife_blocks must be an integer >= 0, got "
                             f"{self.jackknife_blocks!r}")
        if self.scale not in SCALE_MODES:
            raise ValueError(f"scale must be one of {SCALE_MODES}, got {self.scale!r}")
        return self


@dataclass
class TargetSolution:
    """The target-based answer (the ``board`` block of result.json)."""

    #: (4, 4) X (T_gripper_cam; T_base_cam eye-to-hand), robot units.
    X: np.ndarray
    #: (4, 4) Z (T_base_board; T_gripper_board eye-to-hand), robot units.
    Z: np.ndarray
    #: The bundle adjustment (reprojection, noise, uncertainty, corrected robot poses).
    bundle: BundleResult
    #: The convex relaxation that started it (X, Z and the certificate).
    relaxation: RelaxationResult
    #: Views with a PnP pose and their own PnP reprojection RMS (pixels).
    pnp_views: np.ndarray
    pnp_rms: np.ndarray
    #: Views that see the board but got no PnP pose: [(view, reason)].
    pnp_failed: list = field(default_factory=list)
    #: Views left out because their robot pose is grossly wrong: [{view, rotation_deg,
    #: translation, statistic, threshold}] (the estimated pose error, its statistic and the
    #: threshold it exceeded; see
    #: :func:`solve_target`).
    robot_pose_outliers: list = field(default_factory=list)
    #: Options used.
    options: TargetOptions = field(default_factory=TargetOptions)
    #: The block jackknife that sized the stated 1-sigma (None when ``jackknife_blocks`` is 0).
    jackknife: Optional[JackknifeResult] = None
    #: The board's scale (:mod:`bbhec.target.scale`): ``used`` (the factor the given board
    #: points were multiplied by; 1 where kept as given) and ``sigma_used`` (its 1-sigma, 0
    #: where kept as given), ``prior`` ("auto": {exact, sigma}, the prior's probability of
    #: the given size and the relative 1-sigma otherwise; None in the other modes), ``p_off``
    #: (the posterior probability that the board is off its given size; "auto" only),
    #: ``estimate`` and ``sigma`` (stated:
    #: the larger of ``sigma_model`` and ``sigma_jackknife``) of the factor the given points
    #: should be multiplied by, ``linear`` ({estimate, sigma, rms}: from the PnP poses and the
    #: robot's translations), ``X_per_percent`` (X's change per 1 % of scale: rotation about the
    #: camera axes [deg], translation along the gripper axes [robot units]), ``mode``,
    #: ``action`` ("kept as given", "estimated: the given size is grossly wrong", "estimated",
    #: "estimated under the prior of a printed board's size").
    scale: Optional[dict] = None

    @property
    def covariance_X(self) -> np.ndarray:
        """The stated (6, 6) covariance of X: (ω about the camera axes [rad], δt along the
        gripper axes [robot units]); the bundle adjustment's, its rotation and translation
        blocks scaled by the jackknife's factors (:mod:`bbhec.target.jackknife`)."""
        C = self.bundle.covariance_X
        j = self.jackknife
        C = C.copy() if j is None else inflate(C, j.k_rotation, j.k_translation)
        sc = self.scale
        if sc is not None and sc.get("sigma_used") and sc.get("X_per_unit") is not None:
            # Estimated scale: its uncertainty moves X along ∂X/∂s (radians, robot units).
            d = np.asarray(sc["X_per_unit"], dtype=float)
            C = C + np.outer(d, d) * (sc["sigma_used"] / sc["used"]) ** 2
        return C

    @property
    def rotation_sigma_deg(self) -> np.ndarray:
        """Stated 1-sigma of X's rotation about the camera x/y/z axes, degrees."""
        return np.degrees(np.sqrt(np.maximum(np.diag(self.covariance_X)[:3], 0.0)))

    @property
    def translation_sigma(self) -> np.ndarray:
        """Stated 1-sigma of X's translation along the gripper x/y/z axes, robot units."""
        return np.sqrt(np.maximum(np.diag(self.covariance_X)[3:], 0.0))

    @property
    def reprojection_rms_px(self) -> float:
        return self.bundle.reprojection_rms

    @property
    def reprojection_max_px(self) -> float:
        return self.bundle.reprojection_max

    def to_dict(self) -> dict[str, Any]:
        """The ``board`` block of result.json (FORMAT.md)."""
        b = self.bundle
        out = {
            "X": self.X.tolist(),
            "Z": self.Z.tolist(),
            "rotation_quat_wxyz": quat_wxyz_from_R(self.X[:3, :3]).tolist(),
            "translation": self.X[:3, 3].tolist(),
        }
        out.update(b.to_dict())
        model = dict(out["uncertainty"])
        out["uncertainty"] = dict(model, rotation_deg=self.rotation_sigma_deg.tolist(),
                                  translation=self.translation_sigma.tolist(),
                                  method=self.uncertainty_method, model=model)
        out["jackknife"] = None if self.jackknife is None else self.jackknife.to_dict()
        out["relaxation"] = {"X": self.relaxation.X.tolist(), "Z": self.relaxation.Z.tolist(),
                             **self.relaxation.to_dict()}
        out["pnp"] = {"views": self.pnp_views.tolist(), "rms_px": self.pnp_rms.tolist(),
                      "failed": [[int(v), str(r)] for v, r in self.pnp_failed]}
        out["robot_pose_outliers"] = self.robot_pose_outliers
        out["scale"] = self.scale
        out["options"] = {"robot_noise": self.options.robot_noise,
                          "intrinsics": self.options.intrinsics, "loss": self.options.loss,
                          "robot_rotation": self.options.robot_rotation,
                          "jackknife_blocks": self.options.jackknife_blocks,
                          "scale": self.options.scale}
        out["method"] = ("PnP -> convex relaxation (Clarabel SDP) -> bundle adjustment with "
                         "robot-pose errors and variance component estimation")
        return out

    @property
    def uncertainty_method(self) -> str:
        """How the stated covariance was found (result.json ``uncertainty.method``)."""
        j = self.jackknife
        base = ("board bundle adjustment: Gauss-Newton covariance at the estimated noise "
                "(pixels, robot poses, intrinsics), marginalised over Z and the pose errors")
        return base if j is None else j.describe(base)

    def scale_warning(self, units: Optional[str] = None) -> Optional[str]:
        """A line where the board's given size disagrees with the robot's translations
        (:mod:`bbhec.target.scale`), else None."""
        sc = self.scale
        if sc is None:
            return None
        u = units or "robot units"
        lin = sc["linear"]["estimate"]
        if sc["gross"]:
            if sc["used"] != 1.0:
                return (f"the board's given size disagrees with the robot's translations by a "
                        f"factor {lin:.4g}: its points were scaled by "
                        f"{sc['estimate'] if sc['estimate'] is not None else sc['used']:.5g} "
                        "for the target-based solve; check the square size and its unit")
            return (f"the board's given size disagrees with the robot's translations by a factor "
                    f"{lin:.4g} (kept as given by --board-scale fixed): X's translation is likely "
                    "wrong; check the square size and its unit")
        est, sig = sc["estimate"], sc["sigma"]
        if est is None or sc["mode"] == "free":
            return None
        off = est - 1.0
        if abs(off) <= board_scale.WARN_REL or abs(off) <= board_scale.WARN_Z * sig:
            return None
        if sc.get("prior") is not None:
            t = np.asarray(sc["X_per_percent"][3:], dtype=float) * 100.0 * (sc["used"] - 1.0)
            return (f"the robot's translations put the board {100 * off:+.2g} % off its given "
                    f"size (scale {est:.4f} ± {sig:.2g}): its points were scaled by "
                    f"{sc['used']:.5g} for the target-based solve, which moved X's translation by "
                    f"about ({t[0]:+.3g}, {t[1]:+.3g}, {t[2]:+.3g}) {u}; measure the printed "
                    "board (--board-scale fixed keeps it as given)")
        t = np.asarray(sc["X_per_percent"][3:], dtype=float) * 100.0 * off
        return (f"the robot's translations put the board {100 * off:+.2g} % off its given size "
                f"(scale {est:.4f} ± {sig:.2g}): if its square size is wrong, X's translation is "
                f"off by about ({t[0]:+.3g}, {t[1]:+.3g}, {t[2]:+.3g}) {u}; measure the printed "
                "board, or let bbhec estimate it (--board-scale free)")

    def warnings(self, units: Optional[str] = None) -> list[str]:
        """One line per view left out for a gross robot-pose error, and one where the board's
        scale disagrees with the robot's translations."""
        u = units or "robot units"
        w = self.scale_warning(units)
        return ([] if w is None else [w]) + [
                f"view {o['view']}'s robot pose looks wrong by {o['rotation_deg']:.3g}° / "
                f"{o['translation']:.3g} {u} (statistic {o['statistic']:.3g} over the threshold "
                f"{o.get('threshold', float('nan')):.3g}, against the robot noise "
                "estimated from the other views): left out of the target-based solve"
                for o in self.robot_pose_outliers]

    def summary_lines(self, units: Optional[str] = None) -> list[str]:
        u = units or "robot units"
        b, r = self.bundle, self.relaxation
        px = "px" if b.units == "px" else "(normalised)"
        lines = [f"  board: {len(b.views)} views, {b.n_points} points; reprojection RMS "
                 f"{b.reprojection_rms:.3g} {px}, max {b.reprojection_max:.3g} {px}",
                 f"  relaxation certificate: relative gap {r.relative_gap:.1e}, eigenvalue ratio "
                 f"{r.eigenvalue_ratio:.1e} ({'tight: globally optimal start' if r.relative_gap < 1e-6 and r.eigenvalue_ratio < 1e-4 else 'not tight'})"]
        noise = f"  noise estimated: pixels {b.sigma_px:.3g} {px}"
        if b.sigma_rotation_deg is not None:
            noise += f", robot rotation {b.sigma_rotation_deg:.3g}°"
            if b.robot_rotation == "anisotropic":
                a = b.robot_rotation_sigma_deg
                noise += f" (about gripper x/y/z {a[0]:.3g}°, {a[1]:.3g}°, {a[2]:.3g}°)"
            noise += f", robot translation {b.sigma_translation:.3g} {u}"
        lines.append(noise)
        if b.K is not None:
            k = (f"fx {b.K[0, 0]:.2f} fy {b.K[1, 1]:.2f} cx {b.K[0, 2]:.2f} cy {b.K[1, 2]:.2f}")
            test = b.intrinsics_test
            if test is not None:
                how = ("refined: the data reject the given K" if test["freed"] else
                       "kept as given: the data do not reject them")
                why = (f"likelihood ratio {test['likelihood_ratio']:.3g}, threshold "
                       f"{test['threshold']:.3g}")
                if "cv_relative_difference" in test:
                    if not test["freed"]:
                        how = ("kept as given: a free K predicts held-out views worse by one "
                               "measure" if test.get("cv_worse") else
                               "kept as given: a free K does not predict held-out views better")
                    why += (f"; free K changes the held-out views' pixel error by "
                            f"{100 * test['cv_relative_difference']:+.1f} ± "
                            f"{100 * test['cv_standard_error']:.1f} %, their predictive cost "
                            f"by {test['cv_cost_difference']:+.3g} ± "
                            f"{test['cv_cost_standard_error']:.2g}")
                elif test.get("cv_note"):
                    how, why = "kept as given", why + "; " + test["cv_note"]
                lines.append(f"  intrinsics {how} ({why}): {k}")
            elif b.intrinsics == "free":
                lines.append(f"  intrinsics refined: {k}")
        sc = self.scale
        if sc is not None and sc["estimate"] is not None:
            t = np.asarray(sc["X_per_percent"][3:], dtype=float)
            how = sc["action"]
            if sc.get("p_off") is not None:
                how += (f": off its given size with probability {sc['p_off']:.2g}, points "
                        f"scaled by {sc['used']:.5g}")
            lines.append(f"  board scale from the robot's translations: {sc['estimate']:.5f} ± "
                         f"{sc['sigma']:.2g} of the given size ({how}; linear estimate "
                         f"{sc['linear']['estimate']:.4f}); X's translation moves "
                         f"{np.linalg.norm(t):.3g} {u} per 1 %")
        lines += [f"  warning: {w}" for w in self.warnings(units)]
        s, t = self.rotation_sigma_deg, self.translation_sigma
        lines.append(f"  board 1-sigma rotation about camera x/y/z: {s[0]:.3g}°, {s[1]:.3g}°, "
                     f"{s[2]:.3g}°; translation x/y/z: {t[0]:.3g}, {t[1]:.3g}, {t[2]:.3g} {u}")
        j = self.jackknife
        if j is not None and j.skipped is None:
            lines.append(f"    sized by a block jackknife over {len(j.blocks)} runs of consecutive "
                         f"views: the model's variance x {j.k_rotation:.3g} (rotation), x "
                         f"{j.k_translation:.3g} (translation); the views' errors are "
                         + ("shared by neighbouring views" if max(j.k_rotation, j.k_translation)
                            > 1.5 else "consistent with independent views"))
            big = j.largest_shift()
            v = big["views"]
            lines.append(f"    leaving out views {v[0]}-{v[-1]} moves X most: "
                         f"{big['rotation_deg']:.3g}° / {big['translation']:.3g} {u}")
        elif j is not None:
            lines.append(f"    block jackknife skipped: {j.skipped}")
        return lines


def solve_target(problem, options: Optional[TargetOptions] = None,
                 X_start: Optional[np.ndarray] = None) -> TargetSolution:
    """X and Z from the board (see the module doc).  Raises :class:`TargetError` when it cannot
    run (no board keys, OpenCV missing, fewer than 3 views with a PnP pose).

    ``X_start``: an X to compare the relaxation's start with (e.g. the 2D-2D answer); the bundle
    adjustment starts from whichever of the two has the lower reprojection cost."""
    from ..baselines import opencv
    from ..baselines.scoring import mean_Z, reprojection

    opts = (options or TargetOptions()).check()
    if not problem.has_board:
        raise TargetError("the input has no board keys (board_points, board_uv)")
    ok, why = opencv.available()
    if not ok:
        raise TargetError(f"the target-based solve needs OpenCV for PnP: {why}")
    try:
        poses, G = _board_chain(problem)
    except opencv.BaselineError as exc:
        raise TargetError(str(exc)) from exc
    C = np.array(poses.T_cam_board, dtype=float, copy=True)
    relax = solve_relaxation(G, C, poses.views)
    # The board's scale against the robot's translations (bbhec.target.scale).
    lin = board_scale.linear_scale(G, C, relax.X[:3, :3], relax.Z[:3, :3])
    gross = board_scale.is_gross(lin)
    estimate = opts.scale == "free" or (opts.scale == "auto" and gross)
    used, q = 1.0, problem
    if estimate and math.isfinite(lin["estimate"]) and lin["estimate"] > 0:
        used = lin["estimate"]
        q = _scaled(problem, used)
        C[:, :3, 3] *= used
        relax = solve_relaxation(G, C, poses.views)
    X0, Z0 = relax.X, relax.Z
    if X_start is not None:
        Zs = mean_Z(q, X_start, poses.views, C)
        a = reprojection(q, X0, Z0, poses.views)
        b = reprojection(q, X_start, Zs, poses.views)
        if b["rms"] is not None and (a["rms"] is None or b["rms"] < a["rms"]):
            X0, Z0 = np.asarray(X_start, dtype=float), Zs
    bopts = opts.bundle_options()
    views = poses.views
    ba = bundle_adjust(q, X0, Z0, views, bopts)
    outliers = []
    while opts.robot_noise and len(outliers) < max_pose_outliers(len(poses.views)):
        worst = _worst_pose(ba, q)
        if worst is None:
            break
        outliers.append(worst)
        views = views[views != worst["view"]]
        ba = bundle_adjust(q, ba.X, ba.Z, views, bopts)
    # Re-solved at the estimated scale ("free", or a grossly wrong board), or at its posterior
    # mean under the prior of a printed board's size ("auto"; bbhec.target.scale).
    prior = opts.scale == "auto" and not estimate
    if estimate or prior:
        for _ in range(board_scale.MAX_ROUNDS):
            sc = ba.scale
            if sc is None:
                break
            target = used * sc["estimate"]
            if prior:
                target = board_scale.posterior(target, used * sc["sigma_model"])[0]
            if abs(target - used) <= 0.1 * used * sc["sigma_model"]:
                break
            used = target
            q = _scaled(problem, used)
            ba = bundle_adjust(q, ba.X, ba.Z, views, bopts)
    jack = (block_jackknife(q, ba, opts.loss, opts.jackknife_blocks)
            if opts.jackknife_blocks > 0 else None)
    scale = _scale_report(ba, jack, lin, used, opts.scale, gross, estimate, prior)
    return TargetSolution(X=ba.X, Z=ba.Z, bundle=ba, relaxation=relax, pnp_views=poses.views,
                          pnp_rms=poses.rms, pnp_failed=list(poses.failed), options=opts,
                          robot_pose_outliers=outliers, jackknife=jack, scale=scale)


def _board_chain(problem):
    """The PnP board poses of the views that see the board and the robot poses ``G`` of the
    same views in the form of :mod:`bbhec.target.relaxation` (``G_v Z = X C_v``).  Raises
    :class:`bbhec.baselines.opencv.BaselineError` where PnP cannot run."""
    from ..baselines import opencv

    poses = opencv.board_poses(problem)
    T_bg = np.asarray(problem.T_base_gripper, dtype=float)[poses.views]
    return poses, (inv_T(T_bg) if problem.setup == "eye-in-hand" else T_bg)


def board_scale_check(problem) -> Optional[dict]:
    """The linear estimate of the board's scale from scratch (PnP, the convex relaxation;
    :func:`bbhec.target.scale.linear_scale`), for ``bbhec inspect``: ``{estimate, sigma, rms,
    gross}``; None without OpenCV or with fewer than 3 views with a PnP pose."""
    from ..baselines import opencv

    if not opencv.available()[0]:
        return None
    try:
        poses, G = _board_chain(problem)
    except opencv.BaselineError:
        return None
    if len(poses.views) < 3:
        return None
    relax = solve_relaxation(G, poses.T_cam_board, poses.views)
    out = board_scale.linear_scale(G, poses.T_cam_board, relax.X[:3, :3], relax.Z[:3, :3])
    out["gross"] = board_scale.is_gross(out)
    return out


def _scaled(problem, factor: float):
    """``problem`` with its board points multiplied by ``factor``."""
    from dataclasses import replace

    return replace(problem, board_points=np.asarray(problem.board_points, dtype=float) * factor)


def _scale_report(ba: BundleResult, jack: Optional[JackknifeResult], lin: dict, used: float,
                  mode: str, gross: bool, estimated: bool, prior: bool = False) -> dict:
    """The ``scale`` of :class:`TargetSolution` (see there)."""
    action = ("estimated: the given size is grossly wrong" if estimated and mode == "auto"
              else "estimated" if estimated
              else "estimated under the prior of a printed board's size" if prior
              else "kept as given")
    out = {"mode": mode, "action": action, "used": float(used), "gross": gross,
           "prior": ({"exact": board_scale.PRIOR_EXACT, "sigma": board_scale.PRIOR_REL}
                     if prior else None), "p_off": None,
           "linear": {k: float(v) for k, v in lin.items()}, "estimate": None, "sigma": None,
           "sigma_model": None, "sigma_jackknife": None, "sigma_used": 0.0,
           "X_per_percent": None, "X_per_unit": None}
    sc = ba.scale
    if sc is None:
        if prior:
            out.update(action="kept as given (the robot's translations do not see the scale)",
                       prior=None)
        return out
    sj = None if jack is None or jack.skipped is not None else jack.scale_sigma
    sig_model = used * sc["sigma_model"]
    sig_j = None if sj is None else used * sj
    d = np.asarray(sc["X_per_unit"], dtype=float)
    per = 0.01 * d
    per[:3] = np.degrees(per[:3])
    sigma = float(max(sig_model, sig_j or 0.0))
    est = float(used * sc["estimate"])
    # The 1-sigma of the factor used: the estimate's where estimated, the posterior's under
    # the prior (and p_off, both at the stated sigma, where `used` came from the model's),
    # none where the board is kept as given.
    sig_used, p_off = (sigma if estimated else 0.0), None
    if prior:
        _, sig_used, p_off = board_scale.posterior(est, sigma)
    out.update(estimate=est, sigma_model=float(sig_model), p_off=p_off,
               sigma_jackknife=None if sig_j is None else float(sig_j),
               sigma=sigma, sigma_used=float(sig_used), X_per_percent=per.tolist(),
               X_per_unit=d.tolist())
    return out


#: Family-wise false-alarm rate of the pose-outlier test: the chance that a set whose robot
#: errors are all Gaussian loses a view to it (see :func:`pose_outlier_threshold`).
POSE_OUTLIER_ALPHA = 1e-3
#: ... and whose error moves the board in the image by more than this many pixel sigmas, and
#: by at least POSE_OUTLIER_FLOOR_PX pixels (1e-3 normalised units for normalised input): a
#: pose error under a pixel is no gross error, whatever sigma the corners have (on rendered
#: boards per-view corner biases of 0.1-0.3 px look like pose errors against 0.03 px noise).
POSE_OUTLIER_MIN_PX = 10.0
POSE_OUTLIER_FLOOR_PX = 1.0


@functools.lru_cache(maxsize=None)
def pose_outlier_threshold(n_views: int, alpha: float = POSE_OUTLIER_ALPHA) -> float:
    """The statistic of :func:`_worst_pose` above which the worst of ``n_views`` views is a
    gross robot-pose error, at family-wise level ``alpha``.

    The statistic is ``3 F_ω + 3 F_ρ``, each term a view's squared rotation (translation)
    error over the noise estimated from the *other* n − 1 views, so under Gaussian noise each
    ``F`` is F(3, 3(n − 1))-distributed, not χ²(3)/3: with 10 other views the noise itself is
    uncertain.  And the test is applied to the worst of n views, so each view is tested at
    ``alpha / n`` (Bonferroni).  The threshold is the ``1 − alpha/n`` quantile of that sum,
    by one-dimensional quadrature.  Measured: the χ²(6) 0.999 quantile (22.5) used before
    left out a view of 3.4 sigma rotation error in 11-view halves of koide_calib_a, and X
    moved 2.2° (0.87° in another half) from the full set's X; at 38.2 (n = 11) the view
    stays and the halves are 0.24° and 0.15° from it.  A gross error (the shared koide set's
    view 8: 1.8° / 20 mm, statistic 87 against 34.4 for its 22 views) is still left out."""
    from scipy import integrate, optimize, stats

    nu = 3 * max(int(n_views) - 1, 1)
    level = alpha / max(int(n_views), 1)
    F = stats.f(3, nu)

    def tail(c: float) -> float:
        # P(3 A + 3 B > c) for independent A, B ~ F(3, nu).
        h = c / 3.0
        inner, _ = integrate.quad(lambda a: F.pdf(a) * F.sf(h - a), 0.0, h, limit=200)
        return inner + float(F.sf(h))

    return float(optimize.brentq(lambda c: tail(c) - level, 1.0, 1e5))


def pose_statistics(d: np.ndarray) -> np.ndarray:
    """Per view of the (..., n, 6) pose errors ``d`` (rotation, translation): its squared
    rotation and translation error over the per-axis variance of the *other* views' errors,
    summed (``3 F_ω + 3 F_ρ`` of :func:`pose_outlier_threshold`); shape (..., n)."""
    d = np.asarray(d, dtype=float)
    w2 = np.sum(d[..., :3] ** 2, axis=-1)
    r2 = np.sum(d[..., 3:] ** 2, axis=-1)
    n = d.shape[-2]
    sw2 = np.maximum((w2.sum(axis=-1, keepdims=True) - w2) / (3 * (n - 1)), 1e-60)
    sr2 = np.maximum((r2.sum(axis=-1, keepdims=True) - r2) / (3 * (n - 1)), 1e-60)
    return w2 / sw2 + r2 / sr2


def max_pose_outliers(n_views: int) -> int:
    """At most a fifth of the views (and never below 4 left) are left out as pose outliers."""
    return max(0, min(n_views // 5, n_views - 4))


def _worst_pose(ba: BundleResult, problem) -> Optional[dict]:
    """The view whose robot-pose error is largest against the estimated robot noise, when its
    statistic exceeds :func:`pose_outlier_threshold` and the error is resolvable by the images
    (it moves the board by more than :data:`POSE_OUTLIER_MIN_PX` pixel sigmas); else None.

    A gross pose error (a wrong joint reading, a pose from the wrong view) inflates the robot
    noise the variance components estimate, so the test is a leave-one-out one: the noise is
    re-estimated from the other views' corrections.  When the robot is (nearly) exact that
    noise is (nearly) 0 and any correction would look gross against it; the pixel condition
    keeps such views: a rotation error θ moves the image by about f·θ, a translation error ρ by
    f·|ρ|/depth, and the shift must exceed both POSE_OUTLIER_MIN_PX sigmas and
    POSE_OUTLIER_FLOOR_PX."""
    d = np.asarray(ba.corrections, dtype=float)
    if d.shape[0] < 5 or ba.sigma_rotation_deg is None:
        return None
    w2 = np.sum(d[:, :3] ** 2, axis=1)
    r2 = np.sum(d[:, 3:] ** 2, axis=1)
    n = d.shape[0]
    # Rotation errors whitened by the estimated shape of their covariance (the identity when
    # isotropic), so an error about a noisy axis counts less than one about a quiet axis.
    white = rotation_whitening(ba.rotation_shape)
    stat = pose_statistics(np.concatenate([d[:, :3] @ white.T, d[:, 3:]], axis=1))
    f = float(problem.K[0, 0]) if problem.K is not None else 1.0
    T_cb = inv_T(ba.X)[None] @ (inv_T(ba.T_base_gripper) if problem.setup == "eye-in-hand"
                                else ba.T_base_gripper) @ ba.Z[None]
    depth = np.maximum(np.linalg.norm(T_cb[:, :3, 3], axis=1), 1e-12)
    moved_px = f * (np.sqrt(w2) + np.sqrt(r2) / depth)
    floor = POSE_OUTLIER_FLOOR_PX if problem.K is not None else POSE_OUTLIER_FLOOR_PX / 1000.0
    stat = np.where(moved_px > max(POSE_OUTLIER_MIN_PX * ba.sigma_px, floor), stat, 0.0)
    k = int(np.argmax(stat))
    if stat[k] <= pose_outlier_threshold(n):
        return None
    return {"view": int(ba.views[k]), "rotation_deg": float(np.degrees(np.sqrt(w2[k]))),
            "translation": float(np.sqrt(r2[k])), "statistic": float(stat[k]),
            "threshold": pose_outlier_threshold(n),
            "image_shift_px": float(moved_px[k])}

"""Checks of each pair's recovered camera rotation against the robot's (numpy only).

For a motion ``k = (i, j)`` the camera motion is ``A = X⁻¹ B X`` (ALGORITHM.md §1), so

* **the rotation angles are equal**: ``θ(R_A) = θ(R_B)`` for every X (conjugate rotations have
  the same angle).  ``θ`` is 1-Lipschitz in the rotation distance,
  ``|θ(R) − θ(S)| ≤ ∠(Rᵀ S)``, hence ``|θ(R_A_est) − θ(R_B_meas)|`` is a *lower bound* of the
  combined rotation error of the estimated camera rotation (essential matrix or PnP) and of the
  measured robot motion.  A pair whose mismatch exceeds a tolerance has at least that much
  rotation error: its essential matrix (or board pose) is wrong, or its robot poses are.  This
  needs no estimate of X.
* **the rotations are conjugate by one R_X**: ``R_A = R_Xᵀ R_B R_X``.  With a robust estimate of
  R_X from all pairs (:func:`fit_handeye_rotation`), ``∠(R_A_est, R_Xᵀ R_B R_X)`` also sees
  rotation-axis errors, which the angle test cannot.  It is at least the angle mismatch for
  every R_X, so with one tolerance for both tests it only adds to the angle test.  It is
  applied only where it is justified: enough pairs with non-parallel axes for a fit that is
  robust to a minority of wrong pairs, and a fit that the majority of pairs agree with.

Eye-to-hand: the robot motion is that of the inverted poses, ``B = T_i T_j⁻¹`` (``Problem.R_B``);
its angle equals the eye-in-hand one (``R_i R_jᵀ`` is conjugate to ``(R_iᵀ R_j)ᵀ``), its axis does
not, so :func:`robot_rotations` takes the setup.

**Images paired with the wrong poses** (:func:`pairing_problem`).  The angle test does not
depend on the pose convention (inverting every pose, or the setup, leaves each motion's angle
as it is), so pairs that fail it say that the images and the poses do not belong together,
or that the pair's own estimate is wrong.  When most pairs that reach the test fail it and
the few that pass fit no common hand-eye rotation, the pairing is wrong and those few agree by
chance (koide_calib_a's 22 images with their pose rows shuffled: 144 of 150 pairs failed, 6
passed, whose rotations fit no R_X, median residual 20.8°), and a solve over them would
return a wrong X.  A wrong convention passes the angle test and fails the fit: it is left to
``bbhec solve``'s convention check, which names the reading that fits.  On the real image
sets the angle test failed 0-3 pairs against 32-43 that passed.

**Poses read the wrong way** (:func:`reading_problem`).  Relative rotation angles survive any
reading of the rotations that is an orthogonal map of the quaternions (inversion, the other
setup, and the quaternion order: ``2 acos |<q_i, q_j>|`` does not change when the four
components are permuted), so such a file passes the angle test and only the hand-eye fit sees
it.  Where the fit fails as declared, the other readings are fitted too: the other setup (the
rotations of inverted poses; left to ``bbhec solve``'s convention check, with a note) and the
other quaternion order.  Reading ``x y z w`` as ``w x y z`` cycles the four components, an odd
permutation and so an inversion up to fixed rotations on either side: when the other order
fits, the inverted poses fit as well, and only the translations tell them apart (an even
permutation would be fixed rotations alone, another X that fits as declared; neither format
gives one).  The caller compares the two by a quick solve each
(:func:`bbhec.conventions.quaternion_order_verdict`) and refuses when the other order fits
clearly better (a rendered set read as ``xyz-qwxyz`` for ``xyz-qxyzw`` gave X 1.97 m off with
status optimal).  Where no reading fits, most pairs contradict AX = XB whatever X is, and the
match is refused as well.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..problem import OTHER_SETUP

__all__ = ["rotation_angle_deg", "robot_rotations", "angle_mismatch_deg", "HandEyeRotationFit",
           "fit_handeye_rotation", "handeye_rotation_residuals_deg", "pairing_problem", "ANGLE_FAILED",
           "reading_problem", "ReadingCheck", "QUATERNION_ORDERS", "wrong_pairing", "rejected_by_rotation_fit"]

#: How a pair report's ``skipped`` begins when the pair failed the rotation-angle test.
ANGLE_FAILED = "rotation angles differ"


def rejected_by_rotation_fit(pairs, R_cam, T: np.ndarray, setup: str, tol_deg: float,
                             seed: int = 0) -> Optional[set]:
    """The pairs ``(i, j)`` that the rotation-only hand-eye fit over ``pairs`` (their camera
    rotations ``R_cam``) rejects, or None where the fit is not made (fewer than 4 pairs, or not
    justified): what ``nearest:K`` leaves out after each round (:func:`.pairs.walk_nearest`)."""
    if len(pairs) < 4:
        return None
    fit = fit_handeye_rotation(np.stack(R_cam), robot_rotations(T, pairs, setup), tol_deg, seed=seed)
    if fit.R_X is None:
        return None
    return {tuple(p) for k, p in enumerate(pairs) if not fit.consistent[k]}


def wrong_pairing(reports, n_passed: int, fit: Optional["HandEyeRotationFit"]) -> Optional[str]:
    """:func:`pairing_problem` of a match's pair reports (``skipped`` beginning with
    :data:`ANGLE_FAILED` for the pairs that failed the angle test), the number of pairs that
    passed every per-pair test, and the rotation-only fit over those (None when there are none)."""
    failed = sum(1 for r in reports if r.skipped and r.skipped.startswith(ANGLE_FAILED))
    return pairing_problem(failed, n_passed, fit is not None and fit.R_X is not None)


def pairing_problem(n_angle_failed: int, n_angle_passed: int, fit_applied: bool,
                    what: str = "image pairs") -> Optional[str]:
    """Why the images look paired with the wrong poses (see the module doc), or None.

    ``n_angle_failed`` / ``n_angle_passed``: pairs that reached the rotation-angle test and
    failed / passed it; ``fit_applied``: whether the rotation-only hand-eye fit over the pairs
    that passed was made (it needs at least 4 and a majority that agree); ``what``: how the
    message names them."""
    if fit_applied or n_angle_failed <= n_angle_passed:
        return None
    fit = (f"{'it does' if n_angle_passed == 1 else 'they do'} not make a hand-eye rotation check possible"
           if n_angle_passed < 4 else "they fit no common hand-eye rotation")
    return (f"{n_angle_failed} of {n_angle_failed + n_angle_passed} {what} rotate by another angle than the robot "
            f"and {n_angle_passed} agree, and {fit}: is each image paired with its own pose (the images' order "
            "against the rows of --poses), and are the poses read as written (--pose-format: the quaternion order, "
            "degrees or radians)? If so, the pairs' own motion estimates are wrong (too little overlap or texture)")


#: The other quaternion order of each quaternion pose format (match/poses.py).
QUATERNION_ORDERS = {"xyz-qxyzw": "xyz-qwxyz", "xyz-qwxyz": "xyz-qxyzw"}


@dataclass
class ReadingCheck:
    """What :func:`reading_problem` found."""

    #: A refusal (no reading of the poses fits a hand-eye rotation), else None.
    refusal: Optional[str] = None
    #: A note for the match's summary, else None.
    note: Optional[str] = None
    #: Where the rotations fit when the quaternions are read in the other order: that format
    #: and those poses.  The declared poses inverted then fit as well (the other order cycles
    #: the four components: an inversion up to fixed rotations), so only the translations can
    #: tell the two apart (:func:`bbhec.conventions.quaternion_order_verdict`).
    other_format: Optional[str] = None
    T_other: Optional[np.ndarray] = None


def reading_problem(R_cam: np.ndarray, pairs, T: np.ndarray, setup: str, pose_format: str, reload,
                    declared: "HandEyeRotationFit", tol_deg: float, seed: int = 0) -> ReadingCheck:
    """Which other reading of the poses makes pairs whose rotation angles agree with the
    robot's fit one hand-eye rotation, where the declared reading fits none (``declared``: that
    fit; see the module doc).  ``reload(fmt)`` reads the poses again with another
    ``--pose-format``.  Readings tried: the other setup (the rotations of inverted poses) and,
    for quaternion formats, the other quaternion order.  None that fits: a refusal (most pairs
    then contradict AX = XB whatever X is, so no solve over them can be right).  Nothing is
    said where the declared fit holds or was not made for other reasons (too few pairs,
    parallel axes)."""
    if declared.R_X is not None or "median_residual_deg" not in declared.extra:
        return ReadingCheck()
    other = OTHER_SETUP[setup]
    readings = [(f"--setup {other} (or every pose inverted)", T, other, None)]
    if pose_format in QUATERNION_ORDERS:
        fmt = QUATERNION_ORDERS[pose_format]
        readings.append((f"--pose-format {fmt}", reload(fmt), setup, fmt))
    fits = []
    for label, Tr, st, fmt in readings:
        f = fit_handeye_rotation(R_cam, robot_rotations(Tr, pairs, st), tol_deg, seed=seed)
        if f.R_X is not None:
            fits.append((label, Tr, fmt, f))
    med0 = declared.extra["median_residual_deg"]
    if not fits:
        tried = "; ".join(label for label, *_ in readings)
        return ReadingCheck(refusal=(
            f"the pairs' rotation angles agree with the robot's, but no hand-eye rotation fits their rotations "
            f"(median residual {med0:.2f}° > --max-rotation-mismatch {tol_deg:g}°), nor read with {tried}: are "
            "the poses' rotations read as written (--pose-format), and is the tolerance right for this robot?"))
    for label, Tr, fmt, f in fits:
        if fmt is not None:
            return ReadingCheck(other_format=fmt, T_other=Tr)
    label, _, _, f = fits[0]
    return ReadingCheck(note=(
        f"read with {label}, {int(f.consistent.sum())} of {len(R_cam)} pairs fit one hand-eye rotation (median "
        f"residual {f.extra['median_residual_deg']:.2f}°); as declared none does (median {med0:.2f}°): bbhec "
        "solve's convention check names the reading that fits"))


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) in degrees of (3, 3) or (..., 3, 3) rotations (robust near 0 and 180°)."""
    R = np.asarray(R, float)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    return np.degrees(np.arctan2(0.5 * np.linalg.norm(w, axis=-1), 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1)))


def robot_rotations(T: np.ndarray, pairs, setup: str = "eye-in-hand") -> np.ndarray:
    """(M, 3, 3) rotations of the robot motions ``B`` of the pairs, as the solver uses them:
    ``inv(T_i) T_j`` (eye-in-hand) or, with the inverted poses, ``T_i inv(T_j)`` (eye-to-hand)."""
    R = np.asarray(T, float)[:, :3, :3]
    p = np.asarray(pairs, np.int64).reshape(-1, 2)
    Ri, Rj = R[p[:, 0]], R[p[:, 1]]
    if setup == "eye-to-hand":
        return np.einsum("mij,mkj->mik", Ri, Rj)  # R_i R_jᵀ
    return np.einsum("mji,mjk->mik", Ri, Rj)  # R_iᵀ R_j


def angle_mismatch_deg(R_cam: np.ndarray, R_B: np.ndarray) -> np.ndarray:
    """``|θ(R_cam) − θ(R_B)|`` in degrees, per pair (a lower bound of the rotation error)."""
    return np.abs(rotation_angle_deg(R_cam) - rotation_angle_deg(R_B))


def handeye_rotation_residuals_deg(R_cam: np.ndarray, R_B: np.ndarray, R_X: np.ndarray) -> np.ndarray:
    """``∠(R_cam, R_Xᵀ R_B R_X)`` in degrees, per pair."""
    pred = np.einsum("ji,mjk,kl->mil", R_X, R_B, R_X)
    return rotation_angle_deg(np.einsum("mji,mjk->mik", R_cam, pred))


def _log(R: np.ndarray) -> np.ndarray:
    """(M, 3) rotation vectors of (M, 3, 3) rotations below ~175° (axis ambiguity near 180°)."""
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    s = 0.5 * np.linalg.norm(w, axis=1)
    th = np.arctan2(s, 0.5 * (np.trace(R, axis1=1, axis2=2) - 1))
    return w * (th / np.maximum(2 * s, 1e-300))[:, None]


def _exp(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R minimising Σ |R a_k − b_k|²."""
    U, _, Vt = np.linalg.svd(a.T @ b)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    return Vt.T @ D @ U.T


def _refine(R_cam, R_B, R_X, iters: int = 10) -> np.ndarray:
    """Gauss–Newton on Σ |log(R_camᵀ R_Xᵀ R_B R_X)|² (numeric Jacobian; a handful of pairs)."""
    def res(RX):
        pred = np.einsum("ji,mjk,kl->mil", RX, R_B, RX)
        return _log(np.einsum("mji,mjk->mik", R_cam, pred)).ravel()
    for _ in range(iters):
        r0 = res(R_X)
        J = np.empty((len(r0), 3))
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1e-6
            J[:, k] = (res(R_X @ _exp(d)) - r0) / 1e-6
        step = np.linalg.lstsq(J, -r0, rcond=None)[0]
        R_X = R_X @ _exp(step)
        if np.linalg.norm(step) < 1e-10:
            break
    return R_X


@dataclass
class HandEyeRotationFit:
    """Outcome of :func:`fit_handeye_rotation`."""

    #: (3, 3) the fitted R_X, or None when the check is not justified (see ``note``).
    R_X: Optional[np.ndarray]
    #: (M,) ``∠(R_cam, R_Xᵀ R_B R_X)`` in degrees (NaN when R_X is None).
    residual_deg: np.ndarray
    #: (M,) bool, the pairs within the tolerance (all True when R_X is None).
    consistent: np.ndarray
    #: Why the check was not applied (empty when it was).
    note: str = ""
    extra: dict = field(default_factory=dict)


def fit_handeye_rotation(R_cam: np.ndarray, R_B: np.ndarray, tol_deg: float, *, min_pairs: int = 4,
                         min_rotation_deg: float = 5.0, min_axis_angle_deg: float = 10.0,
                         max_hypotheses: int = 4000, seed: int = 0) -> HandEyeRotationFit:
    """Robust rotation-only hand-eye fit ``R_cam ≈ R_Xᵀ R_B R_X`` and each pair's residual.

    Least median of squares over the pairs: every two pairs whose camera rotations are at least
    ``min_rotation_deg`` (and at most 175°, where the axis is ambiguous) and whose robot axes are
    at least ``min_axis_angle_deg`` apart give an R_X (the rotation taking the camera axes onto
    the robot axes, ``axis_B = R_X axis_A``); the one with the smallest median residual over all
    pairs wins (a fraction of wrong pairs below one half cannot move it far), and it is refined
    by least squares over the pairs within ``tol_deg``.

    Justified only when at least ``min_pairs`` pairs are given, some two of them are usable for a
    hypothesis, and the winning median residual is itself within ``tol_deg`` (the majority agree
    on one R_X); otherwise ``R_X`` is None, nothing is flagged and ``note`` says why.
    """
    R_cam = np.asarray(R_cam, float).reshape(-1, 3, 3)
    R_B = np.asarray(R_B, float).reshape(-1, 3, 3)
    M = len(R_cam)
    nan = np.full(M, np.nan)
    ok = np.ones(M, bool)
    if M < min_pairs:
        return HandEyeRotationFit(None, nan, ok, f"not applied: {M} pairs (< {min_pairs} for a robust fit)")
    th = rotation_angle_deg(R_cam)
    usable = np.flatnonzero((th >= min_rotation_deg) & (th <= 175.0))
    a, b = _log(R_cam), _log(R_B)
    ua = a / np.maximum(np.linalg.norm(a, axis=1), 1e-300)[:, None]
    ub = b / np.maximum(np.linalg.norm(b, axis=1), 1e-300)[:, None]
    combos = [(p, q) for p, q in itertools.combinations(usable.tolist(), 2)
              if np.degrees(np.arccos(min(1.0, abs(float(ub[p] @ ub[q]))))) >= min_axis_angle_deg]
    if not combos:
        return HandEyeRotationFit(None, nan, ok, "not applied: no two pairs with non-parallel rotation axes")
    if len(combos) > max_hypotheses:
        rng = np.random.default_rng(seed)
        combos = [combos[k] for k in sorted(rng.choice(len(combos), max_hypotheses, replace=False))]
    best = None
    for p, q in combos:
        A = np.stack([ua[p], ua[q], np.cross(ua[p], ua[q])])
        B = np.stack([ub[p], ub[q], np.cross(ub[p], ub[q])])
        RX = _kabsch(A, B)
        med = float(np.median(handeye_rotation_residuals_deg(R_cam, R_B, RX)))
        if best is None or med < best[0]:
            best = (med, RX)
    med, RX = best
    if med > tol_deg:
        return HandEyeRotationFit(None, nan, ok, f"not applied: the pairs agree on no hand-eye rotation "
                                                 f"(median residual {med:.2f}° > {tol_deg:g}°)",
                                  extra={"median_residual_deg": med})
    for _ in range(2):
        inl = handeye_rotation_residuals_deg(R_cam, R_B, RX) <= tol_deg
        RX = _refine(R_cam[inl], R_B[inl], RX)
    res = handeye_rotation_residuals_deg(R_cam, R_B, RX)
    return HandEyeRotationFit(RX, res, res <= tol_deg, "", extra={"median_residual_deg": float(np.median(res))})

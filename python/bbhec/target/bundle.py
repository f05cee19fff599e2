"""Bundle adjustment of X and Z on the board's pixel reprojection, with noisy robot poses.

Model (per view v that sees the board, per board point P_p it sees)::

    uv_vp = π(K, dist, inv(X) · G_v(δ_v) · Z · P_p) + e_vp,      e_vp ~ N(0, σ_px² I)
    δ_v   = (ω_v, ρ_v) ~ N(0, diag(σ_ω² C, σ_ρ² I)),                 trace C = 3

``G_v(δ)`` is the view's robot pose as the solver uses it (eye-in-hand ``inv(T_base_gripper_v ·
E(δ))``, eye-to-hand ``T_base_gripper_v · E(δ)``; ``E(ω, ρ) = [exp([ω]×), ρ]``, a rotation about
and a shift along the gripper's own axes), so ``δ_v`` is the error of the robot's reported pose,
one per view, as in the pose-graph formulation of Koide & Menegatti (IEEE RA-L 2019,
koide3/st_handeye_graph).  ``π`` is OpenCV's pinhole + distortion model (:mod:`bbhec.camera`),
distortion fixed.  The intrinsics fx, fy, cx, cy move only where the data reject the given
ones: by default (``intrinsics="auto"``) the solve is run with K fixed and again with fx, fy,
cx, cy free (at the first run's sigmas).  The free K is kept only when (1) the likelihood-ratio
statistic ``2 (cost_fixed − cost_free)`` exceeds the χ²(4) 0.999 quantile
(:data:`INTRINSICS_LR_THRESHOLD`) and (2) the free K predicts views it was not fitted on
better: over :data:`INTRINSICS_CV_FOLDS` folds of the views, both models are fitted on the
other views, and each held-out view is scored twice: (a) its predictive cost, its own robot-pose
error fitted to it under the prior with X, Z, K held (log-likelihood units), and (b) its
median pixel error at its reported robot pose.  The free K is kept when either improves by more
than :data:`INTRINSICS_CV_Z` standard errors of its mean over the views ((b) also by more
than :data:`INTRINSICS_CV_MARGIN` relative) and neither gets worse by more than
:data:`INTRINSICS_CV_Z` standard errors.  Then it is re-solved with K free and the sigmas
estimated again; ``"fixed"`` / ``"free"`` skip the tests.  Why (2): the likelihood ratio assumes
the model is right, and real data are not Gaussian (heavy-tailed robot errors, per-view corner
biases), so it rejects a good K whenever there are many points.  Why two scores: (b) is what a
user sees on a new view, but a wrong principal point is largely absorbed by X's rotation at the
reported poses (a synthetic board with K off by 6 px / 1 %: (b) +12 ± 14 %, (a) −3.9 ± 0.9,
and X 0.44° off with K fixed, 0.09° with K free).  Measured on the shared sets: CS_synthetic_1/2/3
(rendered; the files' K is off by about a pixel) predict held-out views 41-84 % better by (b)
with K free; koide_calib_a (b) 3.6 % worse, (a) within 0.3 standard errors, though its
likelihood ratio is 213 (11x the threshold); kuka_1 (whose likelihood ratio, 0.96, keeps K
anyway) (b) 0.3 % better, (a) 2.7 standard errors worse.  Freeing K on the likelihood ratio
alone made X of two halves of one set differ twice as much as K fixed (mean over three splits:
koide 0.75° / 17 mm against 0.39° / 5.9 mm; kuka_1, where it freed K in some halves, 0.099° /
2.4 mm against 0.087° / 1.2 mm).  Why the veto of a worse measure: on koide3/st_handeye_graph's
calib_b (19 views of koide_calib_a's rig and camera; not shipped) the free K predicts held-out
views' cost better by 2.5 standard errors while their pixel error at the reported poses gets
4.2 ± 2.0 % worse, and it moves cy by 15 px; freed, the target-based X of calib_b was 1.07° /
4.8 mm from calib_a's, kept 0.49° / 3.7 mm (OpenCV's most repeatable across the two: Tsai
0.32°, Daniilidis 3.3 mm).  Unknowns: X (``R_X exp([ω_X]×)``, ``t_X + ρ_X``: rotation about the camera axes,
translation along the gripper axes), Z likewise, and every δ_v.

The cost is the negative log-likelihood, every residual divided by its sigma, under a robust
loss (scipy ``least_squares``, ``soft_l1`` with ``f_scale`` :data:`F_SCALE` sigmas by default) so
a wrong corner or a bad robot pose does not pull the answer.  The Jacobian is sparse (a view's rows depend on X,
Z, K and its own δ_v only) and is a central difference evaluated by column groups: all views'
columns of one δ component are perturbed at once, so a Jacobian costs 2 × (12 + 6 + 4)
evaluations of the vectorised residual whatever the number of views; scipy's trust region
solves its steps by LSMR on the sparse matrix.

**The two noise sources, weighted from the data.**  σ_px, σ_ω and σ_ρ are estimated by variance
component estimation (Förstner 1979; Koch, "Parameter Estimation and Hypothesis Testing in
Linear Models", §3.6): after a solve, each group's variance is rescaled by ``Σ_g w r² / r_g``,
the weighted sum of its normalised squared residuals over its redundancy ``r_g = Σ_{i∈g} (1 −
h_ii)`` (h the hat matrix of the weighted Jacobian), and the problem re-solved until the sigmas settle.
The priors start loose (a tight prior has no redundancy, so it could never be corrected) and
shrink to what the data show.

**The robot's rotation error need not be isotropic.**  A robot's orientation error comes from
its joints, so it is larger about some gripper axes than others (estimated on kuka_1: 0.044°,
0.054°, 0.030° about the gripper's x, y, z; koide_calib_a 0.43°, 0.36°, 0.27°).  With
``robot_rotation="anisotropic"`` (the default) the shape C is estimated once the isotropic
sigmas have settled, by the method of moments (:func:`_rotation_shape`), and the sigmas settle
again under it.  Only where the views resolve the robot's rotation errors: the rotation prior
rows' redundancy must be at least 3 × :data:`ROBOT_ROTATION_MIN_VIEWS` and
:data:`ROBOT_ROTATION_MIN_RESOLVED` of their 3V rows.  Where the images do not resolve them, the
estimated errors are the prior's shrinkage of what the images see, and their scatter has the
shape of the images' information, not of the robot's error (the rendered CS_synthetic sets,
whose robots are exact: redundancy 21-36 % of the rows, so C = I; estimating C there anyway
moved X 0.0006-0.0010° further from the truth on all three).  Measured with ten random halves
of kuka_1 (``examples/split_halves.py --random 10``; two calibrations of one rig): the halves'
X differ 0.0751° / 1.49 mm against 0.0848° / 1.44 mm isotropic (paired difference −0.0097 ±
0.0034° / +0.05 ± 0.03 mm), OpenCV's most repeatable Andreff 0.0723° / 2.27 mm; koide_calib_a's
11-view halves stay isotropic by the redundancy test (0.513° / 5.2 mm either way).  Re-running
with a 3x3 shape re-estimated every round (EM) gave kuka_1 0.072°, but EM moves only by the
resolved fraction per round and had not converged after 40 rounds on a synthetic robot.

**Uncertainty.**  With the sigmas estimated, the covariance of all unknowns is ``(JᵀWJ)⁻¹`` at the
solution; X's 6×6 block gives the 1-sigma about the camera axes (degrees) and along the gripper
axes (robot units), marginalised over Z and the robot-pose errors.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np
from scipy import sparse

from ..camera import normalised_to_pixels
from ..geometry import R_from_rotvecs
from ..refine.lm import levenberg_marquardt
from ..refine.uncertainty import _weights
from .scale import score_test

__all__ = ["BundleOptions", "BundleResult", "bundle_adjust", "F_SCALE", "LOSSES"]

#: Robust loss scale, in sigmas of the normalised residuals.
F_SCALE = 3.0
#: Losses accepted (scipy ``least_squares``).
LOSSES = ("linear", "huber", "soft_l1", "cauchy")
#: How the intrinsics are treated (:attr:`BundleOptions.intrinsics`).
INTRINSICS = ("auto", "fixed", "free")
#: Models of the robot's rotation error (:attr:`BundleOptions.robot_rotation`).
ROBOT_ROTATION = ("anisotropic", "isotropic")
#: "anisotropic" estimates the rotation error's shape only where the views resolve the robot's
#: rotation errors: the redundancy of the rotation prior rows (3V less their leverage) must be
#: at least 3 x ROBOT_ROTATION_MIN_VIEWS (a 3x3 covariance has 6 unknowns; each resolved view
#: gives 3 numbers) and at least ROBOT_ROTATION_MIN_RESOLVED of the 3V rows; otherwise the
#: error stays isotropic (module doc).
ROBOT_ROTATION_MIN_VIEWS = 10
ROBOT_ROTATION_MIN_RESOLVED = 0.5
#: χ²(4) 0.999 quantile: the likelihood-ratio statistic above which "auto" frees fx, fy, cx, cy.
INTRINSICS_LR_THRESHOLD = 18.467
#: "auto" also asks the free K to predict held-out views better (module doc): folds of the
#: views, the relative drop of the per-view median pixel error it must exceed on average, and
#: the standard errors of that average it must exceed (a one-sided z-test).
INTRINSICS_CV_FOLDS = 5
INTRINSICS_CV_MARGIN = 0.05
INTRINSICS_CV_Z = 2.0
#: Fewer views than this: "auto" keeps the given K (too few to free four intrinsics and
#: cross-validate them).
INTRINSICS_MIN_VIEWS = 6


@dataclass
class BundleOptions:
    """Options of :func:`bundle_adjust`."""

    #: Model the robot's reported poses as noisy (one 6-dof error per view, with estimated
    #: sigmas).  False: the poses are exact and only X and Z move (plain bundle adjustment).
    robot_noise: bool = True
    #: Intrinsics fx, fy, cx, cy (distortion stays as given; pixel input only): ``"auto"``
    #: free only when a likelihood-ratio test rejects the given ones (module doc), ``"fixed"``
    #: as given, ``"free"`` always unknowns.
    intrinsics: str = "auto"
    #: The robot's rotation error: ``"anisotropic"`` (default) a full 3x3 covariance about
    #: the gripper axes, its shape estimated with the sigmas where the views resolve the
    #: robot's errors (:data:`ROBOT_ROTATION_MIN_VIEWS`, :data:`ROBOT_ROTATION_MIN_RESOLVED`;
    #: isotropic otherwise); ``"isotropic"`` one sigma for all three axes.  The translation
    #: error is isotropic either way (module doc).
    robot_rotation: str = "anisotropic"
    #: Starting shape of the rotation covariance ((3, 3), symmetric positive definite, trace
    #: 3; the covariance is ``sigma_rotation_rad² · shape``).  None: the identity.
    rotation_shape: Optional[np.ndarray] = None
    #: Robust loss of scipy ``least_squares`` (one of :data:`LOSSES`).
    loss: str = "soft_l1"
    #: Most rounds of variance component estimation (0: keep the starting sigmas); the rounds
    #: stop when no sigma changes by more than 2 %.
    vce_rounds: int = 10
    #: Most Levenberg-Marquardt iterations of the last solve (it stops earlier once the cost
    #: settles to a relative 1e-12 or the step is negligible).
    max_iterations: int = 50
    #: Starting pixel sigma (pixels; normalised units for normalised input).  None: from the
    #: reprojection RMS of the start.
    sigma_px: Optional[float] = None
    #: Starting robot rotation sigma, radians (loose: the estimate shrinks it).
    sigma_rotation_rad: float = math.radians(0.5)
    #: Starting robot translation sigma, robot units.  None: 1 % of the robot's workspace
    #: (the spread of the gripper positions).
    sigma_translation: Optional[float] = None
    #: Run the score test of the board's scale at the answer (:mod:`bbhec.target.scale`;
    #: :attr:`BundleResult.scale`).  The intrinsics test's internal fits skip it.
    scale_test: bool = True

    def check(self) -> None:
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.intrinsics not in INTRINSICS:
            raise ValueError(f"intrinsics must be one of {INTRINSICS}, got {self.intrinsics!r}")
        if self.robot_rotation not in ROBOT_ROTATION:
            raise ValueError(f"robot_rotation must be one of {ROBOT_ROTATION}, "
                             f"got {self.robot_rotation!r}")
        if self.rotation_shape is not None:
            C = np.asarray(self.rotation_shape, dtype=float)
            if C.shape != (3, 3) or not np.all(np.isfinite(C)) or not np.allclose(C, C.T) \
                    or np.linalg.eigvalsh(C).min() <= 0:
                raise ValueError("rotation_shape must be a (3, 3) symmetric positive definite "
                                 f"matrix, got {C!r}")
        if self.vce_rounds < 0:
            raise ValueError(f"vce_rounds must be >= 0, got {self.vce_rounds}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        for name in ("sigma_px", "sigma_translation"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number or None, got {v!r}")
        if not (math.isfinite(self.sigma_rotation_rad) and self.sigma_rotation_rad > 0):
            raise ValueError(f"sigma_rotation_rad must be positive, got {self.sigma_rotation_rad}")


@dataclass
class BundleResult:
    """What :func:`bundle_adjust` found."""

    #: (4, 4) X and Z (see the module doc for the frames), robot units.
    X: np.ndarray
    Z: np.ndarray
    #: (V_used, 4, 4) the corrected robot poses T_base_gripper of the views used.
    T_base_gripper: np.ndarray
    #: Views used (indices into the problem's views).
    views: np.ndarray
    #: (V_used, 6) the estimated error (ω [rad] about, ρ along the gripper axes) of each used
    #: view's robot pose (zeros without robot noise).
    corrections: np.ndarray
    #: Reprojection RMS / max over every board point seen (pixels, or normalised units).
    reprojection_rms: float
    reprojection_max: float
    #: Estimated noise: pixels (or normalised units), robot rotation (degrees), robot
    #: translation (robot units).  The last two are None without ``robot_noise``.
    sigma_px: float
    sigma_rotation_deg: Optional[float]
    sigma_translation: Optional[float]
    #: 1-sigma of X: rotation about the camera x/y/z axes (degrees) and translation along the
    #: gripper x/y/z axes (robot units); (6, 6) covariance of (ω_X [rad], ρ_X).
    rotation_sigma_deg: np.ndarray
    translation_sigma: np.ndarray
    covariance_X: np.ndarray
    #: The intrinsics used at the answer (3, 3) (pixel input), else None; ``intrinsics`` says
    #: whether they were "fixed" or "free" at the answer, and ``intrinsics_test`` the test of
    #: "auto" (``likelihood_ratio``, ``threshold``, ``freed``), else None.
    K: Optional[np.ndarray]
    intrinsics: str
    intrinsics_test: Optional[dict]
    #: The robust cost at the answer (½ Σ ρ of the normalised residuals).
    cost: float
    #: Robust loss, its scale (sigmas), least-squares evaluations and VCE rounds run.
    loss: str
    f_scale: float
    nfev: int
    vce_rounds: int
    #: Points seen and residual units ("px" or "normalised").
    n_points: int
    units: str
    #: Per view: (view, RMS px) of its own points at the answer.
    per_view_rms: list = field(default_factory=list)
    #: Shape of the robot's rotation-error covariance about the gripper axes ((3, 3), trace 3;
    #: the covariance is ``sigma_rotation_deg² · shape``, degrees²); the identity when
    #: isotropic or without robot noise.  ``robot_rotation`` says which model was used.
    rotation_shape: np.ndarray = field(default_factory=lambda: np.eye(3))
    robot_rotation: str = "isotropic"
    #: Redundancy of each residual group at the last variance component round (its number of
    #: rows less their leverage: how many of them the data check), e.g. ``{"pixel": ...,
    #: "rotation": ..., "translation": ...}``; empty without VCE rounds.
    redundancy: dict = field(default_factory=dict)
    #: The score test of the board's scale at the answer (:func:`bbhec.target.scale.score_test`:
    #: ``estimate`` of the factor the board points should be multiplied by, ``sigma_model``,
    #: ``statistic``, ``X_per_unit``); None where the scale is not observed.
    scale: Optional[dict] = None

    @property
    def robot_rotation_sigma_deg(self) -> Optional[np.ndarray]:
        """1-sigma of the robot's rotation error about the gripper x/y/z axes (degrees)."""
        if self.sigma_rotation_deg is None:
            return None
        return self.sigma_rotation_deg * np.sqrt(np.diag(self.rotation_shape))

    def to_dict(self) -> dict:
        return {
            "reprojection_rms_px": self.reprojection_rms,
            "reprojection_max_px": self.reprojection_max,
            "units": self.units,
            "points": self.n_points,
            "views": self.views.tolist(),
            "noise": {"pixel": self.sigma_px, "robot_rotation_deg": self.sigma_rotation_deg,
                      "robot_translation": self.sigma_translation,
                      "robot_rotation_model": self.robot_rotation,
                      "robot_rotation_axes_deg": (None if self.sigma_rotation_deg is None else
                                                  self.robot_rotation_sigma_deg.tolist()),
                      "robot_rotation_shape": self.rotation_shape.tolist(),
                      "redundancy": {k: float(v) for k, v in self.redundancy.items()},
                      "method": "variance component estimation"},
            "uncertainty": {"rotation_deg": self.rotation_sigma_deg.tolist(),
                            "rotation_frame": "camera axes (x, y, z)",
                            "translation": self.translation_sigma.tolist(),
                            "translation_frame": "gripper axes (x, y, z) of X's translation"},
            "loss": self.loss, "f_scale": self.f_scale, "nfev": self.nfev,
            "vce_rounds": self.vce_rounds,
            "K": None if self.K is None else self.K.tolist(),
            "intrinsics": self.intrinsics, "intrinsics_test": self.intrinsics_test,
            "per_view_rms": [[int(v), float(r)] for v, r in self.per_view_rms],
        }


def rotation_whitening(C: np.ndarray) -> np.ndarray:
    """``inv(chol(C))`` for a rotation-error shape C: ``W ω`` has identity covariance shape
    (the prior rows of the bundle adjustment, and the pose-outlier statistic)."""
    return np.linalg.inv(np.linalg.cholesky(np.asarray(C, dtype=float)))


class _Model:
    """The residual vector of the module doc and its grouped finite-difference Jacobian.

    Unknowns ``p``: ω_X, ρ_X, ω_Z, ρ_Z (12), then δ_v (6 per view, with robot noise), then
    (fx, fy, cx, cy) offsets (4, when the intrinsics are free).  Residual rows: 2 per
    observation (view-major), then the priors: 3V robot rotation, 3V robot translation (with
    robot noise).
    """

    def __init__(self, setup, T_bg, pts, uv, seen, K, dist, X0, Z0, robot_noise, intrinsics):
        self.eye_in_hand = setup == "eye-in-hand"
        self.T_bg = np.asarray(T_bg, dtype=float)
        self.V = len(self.T_bg)
        vi, pi = np.nonzero(seen)
        self.view_of = vi                        # view of each observation (view-major)
        self.pts = np.asarray(pts, dtype=float)[pi]
        self.obs = uv[seen]
        self.K0 = None if K is None else np.asarray(K, dtype=float)
        self.dist = dist
        self.X0, self.Z0 = np.asarray(X0, float), np.asarray(Z0, float)
        self.robot_noise = robot_noise
        self.k_mode = "fixed" if K is None else intrinsics
        self.n_obs = len(self.obs)
        self.i_delta = 12
        self.i_K = 12 + (6 * self.V if robot_noise else 0)
        self.n_par = self.i_K + (0 if self.k_mode == "fixed" else 4)
        self.sig = {"pixel": 1.0, "rotation": 1.0, "translation": 1.0}
        self.set_rotation_shape(np.eye(3))
        # Row layout.
        n = 2 * self.n_obs
        self.groups = {"pixel": slice(0, n)}
        if robot_noise:
            self.groups["rotation"] = slice(n, n + 3 * self.V)
            self.groups["translation"] = slice(n + 3 * self.V, n + 6 * self.V)
            n += 6 * self.V
        self.n_rows = n
        rows_view = np.full(n, -1)
        rows_view[:2 * self.n_obs] = np.repeat(vi, 2)
        if robot_noise:
            rows_view[self.groups["rotation"]] = np.repeat(np.arange(self.V), 3)
            rows_view[self.groups["translation"]] = np.repeat(np.arange(self.V), 3)
        self.rows_view = rows_view

    def set_rotation_shape(self, C: np.ndarray) -> None:
        """The robot rotation error's covariance is ``sig["rotation"]² · C``: its prior rows are
        whitened by :func:`rotation_whitening`."""
        self.rotation_shape = np.asarray(C, dtype=float)
        self.rotation_white = rotation_whitening(self.rotation_shape)

    # -- unknowns -------------------------------------------------------------------------------
    def split(self, p):
        X = np.eye(4)
        Z = np.eye(4)
        X[:3, :3] = self.X0[:3, :3] @ R_from_rotvecs(p[0:3])[0]
        X[:3, 3] = self.X0[:3, 3] + p[3:6]
        Z[:3, :3] = self.Z0[:3, :3] @ R_from_rotvecs(p[6:9])[0]
        Z[:3, 3] = self.Z0[:3, 3] + p[9:12]
        if self.robot_noise:
            d = p[self.i_delta:self.i_K].reshape(self.V, 6)
        else:
            d = np.zeros((self.V, 6))
        K = self.K0
        if self.k_mode != "fixed":
            k = self.i_K
            K = self.K0.copy()
            K[0, 0] += p[k]
            K[1, 1] += p[k + 1]
            K[0, 2] += p[k + 2]
            K[1, 2] += p[k + 3]
        return X, Z, d, K

    def robot(self, d):
        """Corrected T_base_gripper (V, 4, 4) for robot-pose errors d (V, 6)."""
        E = np.zeros((self.V, 4, 4))
        E[:, :3, :3] = R_from_rotvecs(d[:, :3])
        E[:, :3, 3] = d[:, 3:]
        E[:, 3, 3] = 1.0
        return self.T_bg @ E

    def project(self, p):
        """(n, 2) predicted observations and the robot-pose errors (V, 6)."""
        X, Z, d, K = self.split(p)
        T = self.robot(d)
        RXt = X[:3, :3].T
        if self.eye_in_hand:   # inv(X) inv(T_bg) Z
            R = RXt[None] @ np.swapaxes(T[:, :3, :3], 1, 2)
            t = np.einsum("vij,vj->vi", R, Z[:3, 3][None] - T[:, :3, 3]) - (RXt @ X[:3, 3])[None]
            R = R @ Z[:3, :3][None]
        else:                  # inv(X) T_bg Z
            R = RXt[None] @ T[:, :3, :3] @ Z[:3, :3][None]
            t = np.einsum("ij,vj->vi", RXt, np.einsum("vij,j->vi", T[:, :3, :3], Z[:3, 3])
                          + T[:, :3, 3] - X[:3, 3][None])
        v = self.view_of
        pc = np.einsum("nij,nj->ni", R[v], self.pts) + t[v]
        z = pc[:, 2]
        xy = pc[:, :2] / np.where(np.abs(z) > 1e-12, z, 1e-12)[:, None]
        if K is not None:
            xy = normalised_to_pixels(xy, K, self.dist)
        return xy, d

    def residuals(self, p):
        xy, d = self.project(p)
        out = [((xy - self.obs) / self.sig["pixel"]).reshape(-1)]
        if self.robot_noise:
            out.append((d[:, :3] @ self.rotation_white.T / self.sig["rotation"]).reshape(-1))
            out.append((d[:, 3:] / self.sig["translation"]).reshape(-1))
        return np.concatenate(out)

    def steps(self) -> np.ndarray:
        s = np.full(self.n_par, 1e-6)
        L = max(np.linalg.norm(self.X0[:3, 3]), np.linalg.norm(self.Z0[:3, 3]), 1e-9)
        s[3:6] = s[9:12] = 1e-6 * L
        if self.robot_noise:
            s[self.i_delta:self.i_K] = np.tile([1e-6] * 3 + [1e-6 * L] * 3, self.V)
        if self.k_mode != "fixed":
            s[self.i_K:] = 1e-6 * max(float(self.K0[0, 0]), 1.0)
        return s

    def jacobian(self, p):
        """Central differences by column groups, as a sparse (rows × unknowns) matrix."""
        steps = self.steps()
        rows, cols, vals = [], [], []
        all_rows = np.arange(self.n_rows)
        global_cols = list(range(12)) + list(range(self.i_K, self.n_par))
        for j in global_cols:
            e = np.zeros(self.n_par)
            e[j] = steps[j]
            d = (self.residuals(p + e) - self.residuals(p - e)) / (2 * steps[j])
            nz = np.flatnonzero(d)
            rows.append(nz)
            cols.append(np.full(nz.size, j))
            vals.append(d[nz])
        if self.robot_noise:
            own = all_rows[self.rows_view >= 0]
            for c in range(6):
                cj = self.i_delta + 6 * np.arange(self.V) + c
                e = np.zeros(self.n_par)
                e[cj] = steps[cj]
                d = (self.residuals(p + e) - self.residuals(p - e)) / (2 * steps[cj[0]])
                # Each row moves only with its own view's column.
                rows.append(own)
                cols.append(cj[self.rows_view[own]])
                vals.append(d[own])
        return sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                 shape=(self.n_rows, self.n_par))


def _information(J, w) -> tuple[np.ndarray, np.ndarray]:
    """(H = JᵀWJ dense, its pseudo-inverse)."""
    Jw = sparse.diags(w) @ J
    H = np.asarray((J.T @ Jw).todense())
    return H, np.linalg.pinv(H, rcond=1e-13, hermitian=True)


def _hat_diag(J, w, Hinv) -> np.ndarray:
    """diag(W½ J H⁻¹ Jᵀ W½): each row's leverage in the weighted problem."""
    JH = np.asarray(J @ Hinv)
    return w * np.asarray(J.multiply(JH).sum(axis=1)).reshape(-1)


def _robust_cost(r: np.ndarray, loss: str) -> float:
    """½ Σ ρ(r²) with scipy's losses at ``f_scale`` :data:`F_SCALE`."""
    z = (r / F_SCALE) ** 2
    if loss == "linear":
        rho = z
    elif loss == "huber":
        rho = np.where(z <= 1, z, 2 * np.sqrt(np.maximum(z, 0)) - 1)
    elif loss == "soft_l1":
        rho = 2 * (np.sqrt(1 + z) - 1)
    else:
        rho = np.log1p(z)
    return 0.5 * F_SCALE ** 2 * float(np.sum(rho))


def _levenberg_marquardt(model: "_Model", p: np.ndarray, loss: str, max_iter: int = 50
                         ) -> tuple[np.ndarray, np.ndarray, "sparse.csr_matrix", np.ndarray, int]:
    """Minimise Σ ρ(r²) by Levenberg–Marquardt on the IRLS-weighted normal equations.

    The robust cost is scipy's ``ρ`` (``f_scale`` :data:`F_SCALE`); each step solves
    ``(JᵀWJ + λ diag(JᵀWJ)) Δ = −JᵀW r`` with ``W = ρ'`` at the current residuals, dense in the
    unknowns (at most a few hundred).  Written here rather than calling scipy ``least_squares``
    because its sparse (LSMR) steps took 20-60x longer on the real sets, measured.
    Returns (p, residuals, Jacobian, weights, residual evaluations).
    """
    scale = model.steps() * 1e3
    last: dict = {}

    def linearise(st):
        q, r = st
        J = last["J"] = model.jacobian(q)
        w = _weights(r, loss, F_SCALE)
        H, _ = _information_only(J, w)
        g = J.T @ (w * r)
        d = np.maximum(np.diag(H), 1e-12 * max(float(np.max(np.diag(H))), 1e-300))

        def solve(lam):
            try:
                step = -np.linalg.solve(H + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                return None
            q_new = q + step
            small = bool(np.all(np.abs(step) <= 1e-10 * np.maximum(np.abs(q_new), scale)))
            return (q_new, model.residuals(q_new)), small
        return solve

    r = model.residuals(p)
    out = levenberg_marquardt((p, r), lambda st: _robust_cost(st[1], loss), linearise,
                              max_iter=max_iter, lam=1e-4, lam_min=1e-10, rel_tol=1e-12,
                              tries=12)
    p, r = out.state
    w = _weights(r, loss, F_SCALE)
    nfev = 1 + out.evaluations + out.iterations * 2 * (12 + 6 + 4)
    J = last["J"]
    if out.reason == "max_iter":
        # Stopped mid-descent: the caller's variance components need the Jacobian here.
        J = model.jacobian(p)
        nfev += 2 * (12 + 6 + 4)
    return p, r, J, w, nfev


def _information_only(J, w) -> tuple[np.ndarray, None]:
    Jw = sparse.diags(w) @ J
    return np.asarray((J.T @ Jw).todense()), None


def bundle_adjust(problem, X0: np.ndarray, Z0: np.ndarray, views: np.ndarray,
                  options: Optional[BundleOptions] = None) -> BundleResult:
    """Refine X and Z (and the robot-pose errors, the intrinsics) on the board reprojection of
    ``views`` (views that see the board), started at (X0, Z0)."""
    from threadpoolctl import threadpool_limits

    # The linear algebra is on matrices of a few hundred rows: BLAS threads only contend
    # (measured: a 106x106 solve took 44 ms with the default threads on a loaded 2-core box).
    opts = options or BundleOptions()
    opts.check()
    with threadpool_limits(limits=1, user_api="blas"):
        if opts.intrinsics != "auto" or problem.K is None:
            return _bundle_adjust(problem, X0, Z0, views, opts)
        fixed = _bundle_adjust(problem, X0, Z0, views, replace(opts, intrinsics="fixed"))
        free = _bundle_adjust(problem, fixed.X, fixed.Z, views, replace(
            opts, intrinsics="free", vce_rounds=0, scale_test=False, sigma_px=fixed.sigma_px,
            sigma_rotation_rad=math.radians(fixed.sigma_rotation_deg or 1e-9) if opts.robot_noise
            else opts.sigma_rotation_rad,
            sigma_translation=fixed.sigma_translation if opts.robot_noise else None,
            rotation_shape=fixed.rotation_shape))
        lr = 2.0 * (fixed.cost - free.cost)
        test = {"likelihood_ratio": float(lr), "threshold": INTRINSICS_LR_THRESHOLD,
                "freed": bool(lr > INTRINSICS_LR_THRESHOLD)}
        if test["freed"]:
            test.update(_intrinsics_cross_validation(problem, fixed, opts))
            test["freed"] = bool(test["cv_freed"])
        if not test["freed"]:
            fixed.intrinsics_test, fixed.nfev = test, fixed.nfev + free.nfev
            return fixed
        # Freed: the sigmas were estimated with the wrong K (the robot's noise absorbed part of
        # it), so estimate them again with K free.
        out = _bundle_adjust(problem, free.X, free.Z, views, replace(opts, intrinsics="free"))
        out.intrinsics_test, out.nfev = test, fixed.nfev + free.nfev + out.nfev
        return out


def _view_model(problem, ba: BundleResult, views: np.ndarray, robot_noise: bool) -> "_Model":
    """A model of ``views`` alone at ``ba``'s X, Z, K and sigmas (for views ``ba`` was not
    fitted on)."""
    views = np.asarray(views, dtype=np.int64)
    m = _Model(problem.setup, np.asarray(problem.T_base_gripper, dtype=float)[views],
               problem.board_points, np.asarray(problem.board_uv, dtype=float)[views],
               problem.board_seen[views], ba.K if ba.K is not None else problem.K, problem.dist,
               ba.X, ba.Z, robot_noise, "fixed")
    m.sig = {"pixel": ba.sigma_px,
             "rotation": math.radians(ba.sigma_rotation_deg or 1e-9),
             "translation": ba.sigma_translation or 1e-12}
    m.set_rotation_shape(ba.rotation_shape)
    return m


def predicted_view_errors(problem, ba: BundleResult, views: np.ndarray) -> np.ndarray:
    """Per view of ``views``: the median distance (pixels, or normalised units) between its
    board points and their projection by ``ba``'s X, Z and K at the view's *reported* robot
    pose (a view ``ba`` was not fitted on has no pose correction)."""
    m = _view_model(problem, ba, views, False)
    xy, _ = m.project(np.zeros(m.n_par))
    d = np.sqrt(np.sum((xy - m.obs) ** 2, axis=1))
    return np.array([float(np.median(d[m.view_of == k])) for k in range(len(views))])


def held_out_view_costs(problem, ba: BundleResult, views: np.ndarray, loss: str) -> np.ndarray:
    """Per view of ``views``: the robust cost (negative log-likelihood, ½ Σ ρ of the normalised
    residuals) of its board points and its own robot-pose error, that error fitted to the view
    under the robot-noise prior at ``ba``'s sigmas, with X, Z and K held at ``ba``'s.  The
    predictive fit of a view ``ba`` was not fitted on, free of that view's robot error."""
    from scipy.optimize import least_squares

    out = []
    for v in np.asarray(views, dtype=np.int64):
        m = _view_model(problem, ba, [v], True)

        def f(q, m=m):
            p = np.zeros(m.n_par)
            p[m.i_delta:m.i_K] = q
            return m.residuals(p)

        fit = least_squares(f, np.zeros(6), loss=loss, f_scale=F_SCALE,
                            x_scale=np.concatenate([np.full(3, m.sig["rotation"]),
                                                    np.full(3, m.sig["translation"])]))
        out.append(_robust_cost(f(fit.x), loss))
    return np.array(out)


def _intrinsics_cross_validation(problem, fixed: BundleResult, opts: BundleOptions) -> dict:
    """Test (2) of the module doc: does a free K predict held-out views better than the given
    one?  Fold fits start at the full fixed-K answer and keep its sigmas (no VCE rounds).

    Two measures per held-out view, and the free K is kept when either is significantly
    better (mean over the views beyond INTRINSICS_CV_Z standard errors): (a) the view's
    predictive cost, its own robot-pose error fitted under the prior
    (:func:`held_out_view_costs`; log-likelihood units), which sees the camera model free of
    that view's robot error (a wrong principal point that X's rotation absorbs at the reported
    poses shows here); (b) the relative change of its median pixel error at the reported pose
    (:func:`predicted_view_errors`), which must also exceed INTRINSICS_CV_MARGIN: what a user
    sees on a new view."""
    views = np.asarray(fixed.views, dtype=np.int64)
    if views.size < INTRINSICS_MIN_VIEWS or not opts.robot_noise:
        why = (f"{views.size} views: too few to free and cross-validate the intrinsics (at "
               f"least {INTRINSICS_MIN_VIEWS})" if views.size < INTRINSICS_MIN_VIEWS else
               "without robot noise the held-out views cannot be tested")
        return {"cv_freed": False, "cv_note": why}
    folds = min(INTRINSICS_CV_FOLDS, views.size)
    sig = dict(sigma_px=fixed.sigma_px, vce_rounds=0,
               sigma_rotation_rad=math.radians(max(fixed.sigma_rotation_deg or 0.0, 1e-9)),
               sigma_translation=max(fixed.sigma_translation or 0.0, 1e-12),
               rotation_shape=fixed.rotation_shape)
    rel, dcost = [], []
    for k in range(folds):
        held = views[k::folds]
        train = np.setdiff1d(views, held)
        a = _bundle_adjust(problem, fixed.X, fixed.Z, train,
                           replace(opts, intrinsics="fixed", scale_test=False, **sig))
        b = _bundle_adjust(problem, a.X, a.Z, train,
                           replace(opts, intrinsics="free", scale_test=False, **sig))
        ea = predicted_view_errors(problem, a, held)
        eb = predicted_view_errors(problem, b, held)
        rel.append((eb - ea) / np.maximum(ea, 1e-300))
        dcost.append(held_out_view_costs(problem, b, held, opts.loss)
                     - held_out_view_costs(problem, a, held, opts.loss))
    rel, dcost = np.concatenate(rel), np.concatenate(dcost)
    n = rel.size

    def mean_se(x):
        return float(x.mean()), float(x.std(ddof=1) / math.sqrt(n)) if n > 1 else float("inf")

    m_rel, se_rel = mean_se(rel)
    m_cost, se_cost = mean_se(dcost)
    freed, worse = intrinsics_cv_decision(m_rel, se_rel, m_cost, se_cost)
    return {"cv_relative_difference": m_rel, "cv_standard_error": se_rel,
            "cv_cost_difference": m_cost, "cv_cost_standard_error": se_cost,
            "cv_views": int(n), "cv_margin": INTRINSICS_CV_MARGIN, "cv_z": INTRINSICS_CV_Z,
            "cv_worse": worse, "cv_freed": freed}


def intrinsics_cv_decision(m_rel: float, se_rel: float, m_cost: float,
                           se_cost: float) -> tuple[bool, bool]:
    """``(freed, worse)`` from the held-out views' mean relative pixel-error change (free K −
    given K, over given K) and mean predictive-cost change, with their standard errors: freed
    where either is better by more than :data:`INTRINSICS_CV_Z` standard errors (the pixel
    error also by :data:`INTRINSICS_CV_MARGIN`) and neither is worse by more than
    :data:`INTRINSICS_CV_Z` (no margin): a free K that fits held-out views better only once
    their robot errors are fitted, while their pixels at the reported poses get worse, has
    absorbed robot errors rather than corrected the camera."""
    by_cost = m_cost < 0 and -m_cost > INTRINSICS_CV_Z * se_cost
    by_pixels = m_rel < -INTRINSICS_CV_MARGIN and -m_rel > INTRINSICS_CV_Z * se_rel
    worse = m_cost > INTRINSICS_CV_Z * se_cost or m_rel > INTRINSICS_CV_Z * se_rel
    return bool((by_cost or by_pixels) and not worse), bool(worse)


#: The rotation shape's eigenvalues are kept above this fraction of their mean, so the
#: whitening stays finite when the views leave an axis unexcited.
ROTATION_SHAPE_FLOOR = 1e-3


def _rotation_shape(model: "_Model", p: np.ndarray, Hinv: np.ndarray) -> np.ndarray:
    """The shape (trace 3) of the robot rotation errors' covariance Σ_t, estimated at the
    current solve by the method of moments.

    With the prior Σ = σ² C the solve uses, view v's estimated error is δ̂_v = B_v (δ_v + e_v)
    with ``B_v = I − P_v Σ⁻¹`` (P_v its posterior covariance, the Hinv block; e_v the images'
    error of it), so ``E[δ̂_v δ̂_vᵀ] = B_v Σ_t B_vᵀ + P_v − P_v Σ⁻¹ P_v`` (linear Gaussian
    model; at Σ_t = Σ it is Σ − P_v, the fixed point of EM and of the scalar variance
    components).  Summed over the views that is linear in Σ_t, and solving it gives an
    unbiased estimate in one step, where the EM update ``(Σ δ̂δ̂ᵀ + Σ P_v) / V`` moves only by
    the resolved fraction per round (measured: 40 rounds were not enough for a robot whose
    error is 7.5x larger about one axis).  The shape is normalised to trace 3, so the scalar
    sigma keeps its variance component estimate; its eigenvalues are kept above
    :data:`ROTATION_SHAPE_FLOOR` of their mean."""
    _, _, d, _ = model.split(p)
    Sigma = model.sig["rotation"] ** 2 * model.rotation_shape
    Sigma_inv = np.linalg.inv(Sigma)
    M = np.zeros((9, 9))
    rhs = np.zeros((3, 3))
    for v in range(model.V):
        i = model.i_delta + 6 * v
        P = Hinv[i:i + 3, i:i + 3]
        B = np.eye(3) - P @ Sigma_inv
        M += np.kron(B, B)
        rhs += np.outer(d[v, :3], d[v, :3]) - (P - P @ Sigma_inv @ P)
    S = np.linalg.lstsq(M, rhs.reshape(-1), rcond=None)[0].reshape(3, 3)
    S = 0.5 * (S + S.T)
    lam, U = np.linalg.eigh(S)
    lam = np.maximum(lam, ROTATION_SHAPE_FLOOR * max(float(np.abs(lam).mean()), 1e-300))
    C = (U * lam) @ U.T
    return 3.0 * C / np.trace(C)


def _bundle_adjust(problem, X0, Z0, views, opts: BundleOptions) -> BundleResult:
    views = np.asarray(views, dtype=np.int64)
    seen = problem.board_seen[views]
    uv = np.asarray(problem.board_uv, dtype=float)[views]
    K = None if problem.K is None else np.asarray(problem.K, dtype=float)
    dist = None if problem.dist is None else np.asarray(problem.dist, dtype=float)
    T_bg = np.asarray(problem.T_base_gripper, dtype=float)[views]
    model = _Model(problem.setup, T_bg, problem.board_points, uv, seen, K, dist, X0, Z0,
                   opts.robot_noise, opts.intrinsics)
    p = np.zeros(model.n_par)
    xy0, _ = model.project(p)
    rms0 = float(np.sqrt(np.mean(np.sum((xy0 - model.obs) ** 2, axis=1))))
    spread = float(np.sqrt(np.mean(np.sum((T_bg[:, :3, 3] - T_bg[:, :3, 3].mean(0)) ** 2, 1))))
    spread = max(spread, 1e-9)
    model.sig["pixel"] = opts.sigma_px or max(rms0 / math.sqrt(2.0), 1e-9 if K is None else 1e-3)
    model.sig["rotation"] = opts.sigma_rotation_rad
    model.sig["translation"] = opts.sigma_translation or 1e-2 * spread
    floors = {"pixel": 1e-9, "rotation": 1e-9, "translation": 1e-9 * spread}
    if opts.rotation_shape is not None:
        model.set_rotation_shape(opts.rotation_shape)
    anisotropic = opts.rotation_shape is not None and not np.allclose(opts.rotation_shape,
                                                                      np.eye(3))
    nfev = 0
    rounds = 0
    redundancy: dict = {}
    # Variance components: first the scalar sigmas (isotropic rotation error); then, where
    # "anisotropic" is asked for and the settled isotropic fit resolves the robot's rotation
    # errors (the redundancy test of ROBOT_ROTATION_MIN_VIEWS), the rotation error's shape is
    # estimated once at that fit (_rotation_shape) and the scalar sigmas settle again under
    # it.  Once, at the isotropic fit: under an anisotropic prior the quiet axes' rows have
    # high leverage, so a test made every round flip-flopped between the two models, and
    # re-estimating the shape every round did not settle (the moment equations become
    # ill-conditioned along the quiet axes; measured on synthetic robots).
    want_shape = opts.robot_noise and opts.robot_rotation == "anisotropic" and not anisotropic
    budget = opts.vce_rounds
    while True:
        last = budget == 0
        # Between sigma updates a few warm-started steps suffice; the last solve converges.
        p, f, J, w, n = _levenberg_marquardt(model, p, opts.loss,
                                             max_iter=opts.max_iterations if last else 4)
        nfev += n
        if last:
            break
        budget -= 1
        # Variance component estimation on the IRLS-weighted problem.
        _, Hinv = _information(J, w)
        h = _hat_diag(J, w, Hinv)
        changed = False
        for name, sl in model.groups.items():
            red = float(np.sum(w[sl] - h[sl]))
            redundancy[name] = red
            if red < 0.5:
                continue
            factor = min(max(float(np.sum(w[sl] * f[sl] ** 2)) / red, 1e-6), 1e6)
            new = max(model.sig[name] * math.sqrt(factor), floors[name])
            changed = changed or abs(new / model.sig[name] - 1.0) > 0.02
            model.sig[name] = new
        rounds += 1
        if (not changed or budget == 0) and want_shape:
            want_shape = False
            red = redundancy.get("rotation", 0.0)
            if red >= 3 * ROBOT_ROTATION_MIN_VIEWS and \
                    red >= ROBOT_ROTATION_MIN_RESOLVED * 3 * model.V:
                model.set_rotation_shape(_rotation_shape(model, p, Hinv))
                anisotropic, changed, budget = True, True, opts.vce_rounds
        if not changed:
            p, f, J, w, n = _levenberg_marquardt(model, p, opts.loss, opts.max_iterations)
            nfev += n
            break
    f = model.residuals(p)
    w = _weights(f, opts.loss, F_SCALE)
    J = model.jacobian(p)
    _, cov = _information(J, w)
    cX = cov[:6, :6]
    scale = score_test(model, p, f, w, J, cov) if opts.scale_test else None
    X, Z, d, K_out = model.split(p)
    xy, _ = model.project(p)
    dd = np.sqrt(np.sum((xy - model.obs) ** 2, axis=1))
    per_view = []
    for k, v in enumerate(views):
        m = model.view_of == k
        if m.any():
            per_view.append((int(v), float(np.sqrt(np.mean(dd[m] ** 2)))))
    return BundleResult(
        X=X, Z=Z, T_base_gripper=model.robot(d), views=views, corrections=d.copy(),
        reprojection_rms=float(np.sqrt(np.mean(dd ** 2))), reprojection_max=float(dd.max()),
        sigma_px=float(model.sig["pixel"]),
        sigma_rotation_deg=math.degrees(model.sig["rotation"]) if opts.robot_noise else None,
        sigma_translation=float(model.sig["translation"]) if opts.robot_noise else None,
        rotation_sigma_deg=np.degrees(np.sqrt(np.maximum(np.diag(cX)[:3], 0.0))),
        translation_sigma=np.sqrt(np.maximum(np.diag(cX)[3:], 0.0)), covariance_X=cX,
        K=K_out, intrinsics=model.k_mode, intrinsics_test=None,
        cost=_robust_cost(f, opts.loss),
        loss=opts.loss, f_scale=F_SCALE, nfev=nfev, vce_rounds=rounds,
        n_points=int(model.n_obs), units="px" if K is not None else "normalised",
        per_view_rms=per_view, rotation_shape=model.rotation_shape.copy(),
        robot_rotation="anisotropic" if anisotropic else "isotropic", redundancy=redundancy,
        scale=scale)

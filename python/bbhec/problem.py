"""The validated hand-eye problem (what :func:`bbhec.load_corr` returns)."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Optional

import numpy as np

from .geometry import inv_T

__all__ = ["Problem", "SETUPS", "OTHER_SETUP"]

#: The two setups of ALGORITHM.md §1.
SETUPS = ("eye-in-hand", "eye-to-hand")
#: Each setup's other one.
OTHER_SETUP = {"eye-in-hand": "eye-to-hand", "eye-to-hand": "eye-in-hand"}


@dataclass(eq=False)
class Problem:
    """A validated hand-eye calibration problem, in the solver's terms (ALGORITHM.md §1).

    Build one with :func:`bbhec.load_corr` (from a corr.npz file) or
    :meth:`Problem.from_arrays` (from arrays in memory, same keys and the same checks).
    Do not construct it directly: the fields are assumed valid.
    """

    #: (V, 4, 4) robot pose of each view, gripper -> base, exactly as given in the input
    #: (not inverted for eye-to-hand; :attr:`R_B`/:attr:`t_B` are).
    T_base_gripper: np.ndarray
    #: (M, 2) int64, the views (i, j) of each motion.
    pairs: np.ndarray
    #: (N, 3) unit rays of each correspondence in camera i of its motion (camera frame).
    rays1: np.ndarray
    #: (N, 3) unit rays of the same scene point in camera j.
    rays2: np.ndarray
    #: (N,) int64, the motion (row of :attr:`pairs`) of each correspondence.
    pair_index: np.ndarray
    #: ``"eye-in-hand"`` (X = T_gripper_cam) or ``"eye-to-hand"`` (X = T_base_cam).
    setup: str = "eye-in-hand"
    #: Unit of the robot translations (e.g. ``"m"``), or None when the input does not say.
    units: Optional[str] = None
    #: (M, 3, 3) relative camera rotations from SfM (camera j -> camera i), or None.
    R_cam_rel: Optional[np.ndarray] = None
    #: (4, 4) ground truth X, for evaluation only, or None.
    X_true: Optional[np.ndarray] = None
    #: The corr.npz path this problem was read from (None when built in memory).
    path: Optional[str] = None
    #: SHA-256 (hex) of the corr.npz file's bytes (None when built in memory).
    sha256: Optional[str] = None
    #: Keys of the input that bbhec does not use (e.g. ``X_reference``, ``source``): arrays as
    #: stored, 0-d arrays as Python scalars/strings.
    extras: dict = field(default_factory=dict)
    #: How x1/x2 were given: ``"normalised"`` ((N, 2) normalised image coordinates),
    #: ``"rays"`` ((N, 3) directions) or ``"pixels"`` ((N, 2) pixels with ``K``).
    input_kind: str = "normalised"
    #: (3, 3) intrinsics of pixel input (None otherwise).
    K: Optional[np.ndarray] = None
    #: OpenCV distortion coefficients of pixel input (None when absent).
    dist: Optional[np.ndarray] = None
    #: The file's ``inlier_threshold_deg`` (degrees): correspondences whose angular error cannot
    #: be brought below it are outliers (written by ``bbhec match`` for natural features).  None
    #: when the input does not say (then ``bbhec solve`` is pure L∞ unless told otherwise).
    inlier_threshold_deg: Optional[float] = None
    #: (P, 3) the calibration board's points in its own frame (robot units), or None when the
    #: input has no board keys (FORMAT.md ``board_points``).  Finite, at least 4, not collinear.
    board_points: Optional[np.ndarray] = None
    #: (V, P, 2) where view ``v`` sees board point ``p``, as given in the input: pixels (distorted)
    #: when :attr:`K` is given, else normalised image coordinates; NaN (both coordinates) where
    #: the view does not see the point.  At least 3 views see the board (4 or more finite
    #: points).  None without board keys.  :meth:`board_normalised` gives the undistorted form.
    board_uv: Optional[np.ndarray] = None

    # ----------------------------------------------------------------------------------
    @classmethod
    def from_arrays(
        cls,
        T_base_gripper: Any,
        pairs: Any,
        x1: Any,
        x2: Any,
        pair_index: Any,
        *,
        K: Any = None,
        dist: Any = None,
        setup: Optional[str] = None,
        units: Optional[str] = None,
        R_cam_rel: Any = None,
        X_true: Any = None,
        inlier_threshold_deg: Any = None,
        board_points: Any = None,
        board_uv: Any = None,
        format_version: int = 1,
        extras: Optional[Mapping[str, Any]] = None,
        check_observability: bool = True,
    ) -> "Problem":
        """Build and validate a problem from arrays in memory (the keys of FORMAT.md).

        ``x1``/``x2`` are (N, 2) normalised image coordinates, (N, 3) ray directions, or (N, 2)
        pixels when ``K`` (and optionally ``dist``) is given; see :func:`bbhec.load_corr` for
        every check.  ``board_points`` (P, 3) and ``board_uv`` (V, P, 2; pixels with ``K``, NaN
        where not seen) are the optional board keys.  Raises :class:`bbhec.InputError` on bad input.
        """
        from .io import problem_from_mapping

        data: dict[str, Any] = dict(extras or {})
        data.update(
            format_version=format_version,
            T_base_gripper=T_base_gripper,
            pairs=pairs,
            x1=x1,
            x2=x2,
            pair_index=pair_index,
        )
        for key, value in (("K", K), ("dist", dist), ("setup", setup), ("units", units),
                           ("R_cam_rel", R_cam_rel), ("X_true", X_true),
                           ("inlier_threshold_deg", inlier_threshold_deg),
                           ("board_points", board_points), ("board_uv", board_uv)):
            if value is not None:
                data[key] = value
        return problem_from_mapping(data, source="Problem.from_arrays",
                                    check_observability=check_observability)

    # ----------------------------------------------------------------------------------
    @property
    def n_views(self) -> int:
        """V, the number of robot poses."""
        return int(self.T_base_gripper.shape[0])

    @property
    def n_motions(self) -> int:
        """M, the number of motions (pairs)."""
        return int(self.pairs.shape[0])

    @property
    def n_corr(self) -> int:
        """N, the number of correspondences."""
        return int(self.rays1.shape[0])

    @property
    def solver_poses(self) -> np.ndarray:
        """(V, 4, 4) the poses the solver uses: T_base_gripper, inverted for eye-to-hand."""
        if self.setup == "eye-to-hand":
            return inv_T(self.T_base_gripper)
        return self.T_base_gripper

    @property
    def B(self) -> np.ndarray:
        """(M, 4, 4) gripper motion of each pair, ``inv(P[i]) @ P[j]`` (P = solver poses)."""
        P = self.solver_poses
        return inv_T(P[self.pairs[:, 0]]) @ P[self.pairs[:, 1]]

    @property
    def R_B(self) -> np.ndarray:
        """(M, 3, 3) rotation of each gripper motion (already inverted for eye-to-hand)."""
        return np.ascontiguousarray(self.B[:, :3, :3])

    @property
    def t_B(self) -> np.ndarray:
        """(M, 3) translation of each gripper motion, in the robot's units."""
        return np.ascontiguousarray(self.B[:, :3, 3])

    @property
    def has_board(self) -> bool:
        """True when the input carries the board keys (``board_points``, ``board_uv``)."""
        return self.board_points is not None and self.board_uv is not None

    @property
    def board_seen(self) -> Optional[np.ndarray]:
        """(V, P) bool: view v sees board point p (its ``board_uv`` is finite); None without a
        board."""
        if not self.has_board:
            return None
        return np.isfinite(self.board_uv).all(axis=2)

    @property
    def board_views(self) -> np.ndarray:
        """Indices of the views that see the board (at least 4 board points); empty without one."""
        seen = self.board_seen
        if seen is None:
            return np.zeros(0, dtype=np.int64)
        return np.flatnonzero(seen.sum(axis=1) >= 4).astype(np.int64)

    def board_normalised(self) -> Optional[np.ndarray]:
        """(V, P, 2) the board observations as undistorted normalised image coordinates (NaN
        where not seen): ``board_uv`` itself for normalised input, undistorted through K/dist for
        pixel input.  None without a board."""
        if not self.has_board:
            return None
        if self.K is None:
            return self.board_uv.copy()
        from .camera import undistort_points

        out = np.full(self.board_uv.shape, np.nan)
        seen = self.board_seen
        if seen.any():
            xy, _ = undistort_points(self.board_uv[seen], self.K, self.dist)
            out[seen] = xy
        return out

    @property
    def corr_counts(self) -> np.ndarray:
        """(M,) number of correspondences of each motion."""
        return np.bincount(self.pair_index, minlength=self.n_motions)

    def select(self, corr: Any = None, motions: Any = None) -> "Problem":
        """A new problem with some correspondences and/or motions (no new checks; the views and
        every other field are kept).

        ``corr``: indices or a boolean mask of the correspondences to keep (default all).
        ``motions``: indices of the motions to keep (default: every motion); the kept motions are
        renumbered in the given order and ``pair_index``/``R_cam_rel`` follow.  Motions left
        without correspondences are dropped.  ``extras['source_index']`` is not touched: use
        :meth:`selected_indices` to map back to this problem's correspondences.
        """
        keep = np.ones(self.n_corr, dtype=bool)
        if corr is not None:
            c = np.asarray(corr)
            if c.dtype == bool:
                if c.shape != (self.n_corr,):
                    raise ValueError(f"corr mask has shape {c.shape}, expected ({self.n_corr},)")
                keep &= c
            else:
                m = np.zeros(self.n_corr, dtype=bool)
                m[c.astype(np.int64)] = True
                keep &= m
        order = np.arange(self.n_motions) if motions is None else np.asarray(motions, dtype=np.int64)
        keep &= np.isin(self.pair_index, order)
        present = np.zeros(self.n_motions, dtype=bool)
        present[self.pair_index[keep]] = True
        order = np.array([k for k in order if present[k]], dtype=np.int64)
        new_index = np.full(self.n_motions, -1, dtype=np.int64)
        new_index[order] = np.arange(order.size)
        idx = np.flatnonzero(keep)
        # Correspondences in the new motion order, stable within a motion.
        idx = idx[np.argsort(new_index[self.pair_index[idx]], kind="stable")]
        return replace(
            self,
            pairs=np.ascontiguousarray(self.pairs[order]),
            rays1=np.ascontiguousarray(self.rays1[idx]),
            rays2=np.ascontiguousarray(self.rays2[idx]),
            pair_index=np.ascontiguousarray(new_index[self.pair_index[idx]]),
            R_cam_rel=None if self.R_cam_rel is None else np.ascontiguousarray(self.R_cam_rel[order]),
            extras={**self.extras, "_selected": idx, "_selected_motions": order},
        )

    def selected_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """For a problem made by :meth:`select`: (indices of its correspondences in the parent,
        indices of its motions in the parent).  Identity for any other problem."""
        idx = self.extras.get("_selected")
        mot = self.extras.get("_selected_motions")
        return (np.arange(self.n_corr) if idx is None else np.asarray(idx),
                np.arange(self.n_motions) if mot is None else np.asarray(mot))

    def to_arrays(self) -> dict[str, Any]:
        """The problem as corr.npz arrays (rays as (N, 3) x1/x2), for :func:`bbhec.io.save_corr`.

        Extras are included; the pixel form (K/dist) is not (the rays are already undistorted),
        so ``board_uv`` is written undistorted and normalised (:meth:`board_normalised`).
        """
        out: dict[str, Any] = {}
        for k, v in self.extras.items():
            if not k.startswith("_"):
                out[k] = v
        out.update(
            format_version=np.int64(1),
            T_base_gripper=self.T_base_gripper,
            pairs=self.pairs,
            x1=self.rays1,
            x2=self.rays2,
            pair_index=self.pair_index,
            setup=np.array(self.setup),
        )
        if self.units is not None:
            out["units"] = np.array(self.units)
        if self.R_cam_rel is not None:
            out["R_cam_rel"] = self.R_cam_rel
        if self.X_true is not None:
            out["X_true"] = self.X_true
        if self.inlier_threshold_deg is not None:
            out["inlier_threshold_deg"] = np.float64(self.inlier_threshold_deg)
        if self.has_board:
            out["board_points"] = self.board_points
            out["board_uv"] = self.board_normalised()
        return out

    def _repr_html_(self) -> str:
        """Notebook view: a compact table and the robot's frames in 3D (:mod:`bbhec.report`)."""
        from .report.notebook import problem_html

        return problem_html(self)

    def __repr__(self) -> str:
        src = self.path if self.path is not None else "<memory>"
        return (f"Problem({src!r}, setup={self.setup!r}, views={self.n_views}, "
                f"motions={self.n_motions}, correspondences={self.n_corr}, "
                f"input={self.input_kind}, units={self.units!r})")

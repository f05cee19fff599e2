"""Type stubs of the compiled extension ``bbhec._core`` (Rust, PyO3).

The layer is thin: arrays in, plain dicts out; ``bbhec.api`` wraps them in dataclasses.
Conventions (ALGORITHM.md §1):
  * ``rays_i``/``rays_j``: (N, 3) float64 unit ray directions of each correspondence in camera
    i / camera j of its motion (camera frame).
  * ``motion_index``: (N,) int64, the motion of each correspondence (0..M-1).
  * ``R_B``/``t_B``: (M, 3, 3) / (M, 3): gripper motion ``B = inv(T_base_gripper[i]) @
    T_base_gripper[j]`` (gripper-j -> gripper-i), already inverted for eye-to-hand.
  * ``R``/``t``: the unknown ``gripper_from_camera`` (rotation matrix, translation in the
    robot's units).
All angles are radians.
"""
from typing import Any, Callable, Optional

import numpy as np
from numpy.typing import NDArray

__version__: str

def solve(
    rays_i: NDArray[np.float64],
    rays_j: NDArray[np.float64],
    motion_index: NDArray[np.int64],
    R_B: NDArray[np.float64],
    t_B: NDArray[np.float64],
    options: dict[str, Any],
    prior_rotation: Optional[NDArray[np.float64]] = None,
    progress: Optional[Callable[[dict[str, Any]], None]] = None,
) -> dict[str, Any]:
    """Globally optimal L∞ solve (ALGORITHM.md §4).

    ``options`` keys (all optional; unknown keys raise ValueError):
      rel_tol (1e-3), abs_tol (1e-9 rad), max_translation (None -> 10 x largest |t_B|),
      time_limit_s (None), node_limit (None), threads (0 = all cores), seed (0),
      min_half_side (1e-9 rad), lp_margin (1e-9, relative to the largest |t_B|),
      polish (True), sfm_seed (True: estimate R_A per motion from the rays when no prior),
      second_order_half_side (0.03 rad: kept cubes of at most this half-side also get the
      second-order test, a quarter of it on problems of at most second_order_prefilter
      correspondences; 0 = the plain search), second_order_lifted (False: also the
      sixteen-unknown LP where the second-order test keeps a cube),
      second_order_max_correspondences (16384: the most a second-order test uses, those nearest
      to cutting the cube's first-order witness), second_order_prefilter (256: on larger
      problems a second-order test first runs over this many, the full one only where that
      keeps the cube), second_order_tighten (True: tighten the translation box of a kept
      cube whose box is wide over the test's own rows, for it and its children), coarse_half_side (0.03) and coarse_max_correspondences (256): cubes of
      more than that half-side get the first-order test over every k-th correspondence, at
      most that many (a valid, weaker test; large problems only; every cube gets it first, the
      full test only where it keeps the cube), coarse_first_correspondences (128: a smaller
      subset tested before that one), max_open_cubes (1048576: beyond this many
      open cubes the search goes depth-first, bounding its memory).
    ``prior_rotation``: (3, 3) gripper_from_camera rotation that seeds the upper bound (§5).
    ``progress``: called on the calling thread about 5 times a second with a dict
      {upper_bound, lower_bound, gap, cubes_visited, cubes_pruned, frontier, depth, elapsed_s}
      (radians). lower_bound is certified at every call (no transform with
      |t|_inf <= max_translation has E below it): the least bound proven for the cubes still
      open (each carries the bound its own or an ancestor's test proved) and the threshold the
      discarded cubes were discarded at; 0 until every open cube has one, never falling from
      one call to the next. frontier: the cubes still open (after a stop, those left).
      Ctrl-C cancels: the best answer so far comes back with status "cancelled"; so does a
      KeyboardInterrupt raised by the callback (Ctrl-C while it runs). Any other exception
      it raises stops the search and is raised again here. Once it raised it is not called
      again.

    Returns a dict: R (3,3), t (3,), error (rad, exact E of §2 at (R, t)), lower_bound (rad,
    certified; after a stop (time or node limit, cancel) the bound proven by then, at least the
    last progress call's), gap (rad), tolerance (rad), status ("optimal" | "time_limit" |
    "node_limit" | "cancelled" | "resolution_limit"), errors (N,) rad, support (K,) int64, max_translation
    (resolved t_max), stats {cubes_visited, cubes_pruned, lps, cut_rounds, max_depth,
    min_size_cubes, ub_updates, staged_tests, second_order_tests, second_order_pruned,
    second_order_lps, full_after_mid_tests, full_after_mid_pruned (cubes where the full
    second-order test followed its middle tier by its depth's measured prune rate, and those it
    pruned), second_order_sibling_tests, second_order_sibling_pruned (second-order tests over
    the correspondences that proved the last pruned sibling infeasible, and the cubes they
    pruned), depth_first_batches, cubes_per_depth (list, cubes tested per level),
    first_order_s, second_order_s, staged_s (seconds in each test, summed over the threads),
    wall_time_s, threads}, options (every option used, resolved).
    Raises ValueError with a message naming the array and the fault on bad input
    (shapes, non-finite values, index out of range, unobservable problem).
    """

def evaluate(
    rays_i: NDArray[np.float64],
    rays_j: NDArray[np.float64],
    motion_index: NDArray[np.int64],
    R_B: NDArray[np.float64],
    t_B: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Exact per-correspondence error e (ALGORITHM.md §2), radians, (N,)."""

def lens_rows(
    rays_i: NDArray[np.float64],
    rays_j: NDArray[np.float64],
    motion_index: NDArray[np.int64],
    R_B: NDArray[np.float64],
    t_B: NDArray[np.float64],
    R_center: NDArray[np.float64],
    alpha: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """The four lens constraints of ALGORITHM.md §3 at rotation ``R_center`` and angle alpha.

    Returns (A (K,3), b (K,), corr (K,)): rows ``A[k] @ t <= b[k]``, i.e. ``n·tau <= 0`` with
    ``A = (R_B - I)^T n``, ``b = -n·t_B``, |n| = 1. For each correspondence (in input order) whose
    lens is non-empty (gamma > 2 alpha) exactly four rows, in this order: corner with +e3,
    corner with -e3, the in-plane point at pi/2 - alpha from -p towards q, the in-plane point at
    pi/2 - alpha from q towards -p; where p = R x_i, q = R_B R x_j, e3 = p x q / |p x q|.
    """

def lp_feasible(
    A: NDArray[np.float64],
    b: NDArray[np.float64],
    t_max: float,
    margin: float,
    seed: int = 0,
) -> dict[str, Any]:
    """Our own LP (rust/lp.rs): is there t with A t <= b + margin and |t|_inf <= t_max?

    Solves min_{t,s} s subject to A t - b <= s, |t|_inf <= t_max (rows are used as given).
    Returns {feasible: bool, t: (3,), residual: s* (float: when feasible, the smallest achievable
    max_k (A_k t - b_k) in the box; when infeasible, the running optimum at which the search
    stopped, a lower bound of it that already exceeds the margin), certificate: (k,) int64 row indices (empty when feasible; at most a
    few rows: the LP restricted to those rows and the box is already infeasible at the margin)};
    feasible iff s* <= margin.
    """

def seed_rotation(
    rays_i: NDArray[np.float64],
    rays_j: NDArray[np.float64],
    motion_index: NDArray[np.int64],
    R_B: NDArray[np.float64],
    t_B: NDArray[np.float64],
    R_cam_rel: Optional[NDArray[np.float64]] = None,
) -> Optional[NDArray[np.float64]]:
    """The classical rotation-only estimate of ALGORITHM.md §5 (gripper_from_camera), from
    R_cam_rel when given, else from per-motion essential matrices; None if unobservable."""

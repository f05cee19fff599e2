"""The rotation-search reference (issue #4): a plain, slow, independent implementation of the
search of ALGORITHM.md, in numpy + HiGHS (highspy), against which the Rust solver is tested.

It imports nothing from the rest of ``bbhec`` (a ``bbhec.Problem`` is only read through its
``rays1 rays2 pair_index R_B t_B`` attributes).

* :func:`solve_reference` / :func:`solve_problem`: the branch and bound (§4).
* :func:`exact_errors`: the exact per-correspondence error of §2.
* :func:`lens_rows`: the four lens constraints of §3 in the layout of ``_core.lens_rows``.
* :func:`optimal_translation`: min_t E(R, t) for a fixed rotation.
"""
from .geometry import (Lens, exact_error, exact_error_bisect, lens_normals, lens_support,
                       rotation_distance, rotation_from_rotvec, rotvec_from_rotation)
from .lp import BoxLP, LPResult, dual_bound
from .problems import RawProblem, load_corr_arrays, make_small_problem, problem_arrays
from .search import (ReferenceSolution, default_t_max, exact_errors, lens_rows,
                     optimal_translation, solve_reference)

__all__ = [
    "solve_reference", "solve_problem", "ReferenceSolution", "exact_errors", "lens_rows",
    "optimal_translation", "default_t_max", "Lens", "exact_error", "exact_error_bisect", "lens_support",
    "lens_normals", "rotation_from_rotvec", "rotvec_from_rotation", "rotation_distance",
    "BoxLP", "LPResult", "dual_bound", "RawProblem", "make_small_problem", "load_corr_arrays",
    "problem_arrays",
]


def solve_problem(problem, **kwargs) -> ReferenceSolution:
    """:func:`solve_reference` on a ``bbhec.Problem`` (or :class:`RawProblem`)."""
    return solve_reference(*problem_arrays(problem), **kwargs)

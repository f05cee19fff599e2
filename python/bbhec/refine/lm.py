"""The Levenberg–Marquardt driver shared by the robot-noise refinements (and the board bundle).

Each model owns its linear algebra (a dense solve, a Schur complement over per-motion blocks
or over the scene points); what they share is the damping loop, written once here::

    at the current state: linearise once, then try up to ``tries`` dampings λ:
        the model's damped step at λ; accept it when the cost decreases (λ ← λ/10),
        else λ ← 10 λ
    stop when no damping lowers the cost, when the relative decrease is below ``rel_tol``
    (0: never), when the model says the step was negligible, or after ``max_iter`` iterations

Why not scipy ``least_squares``: these models have a few thousand unknowns whose normal
equations have a block structure scipy cannot use (its sparse LSMR steps took 20-60x longer on
the real sets, measured for the board bundle); the step solvers stay in the models.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

__all__ = ["LMResult", "levenberg_marquardt", "StateMemo", "TRIES"]

#: Dampings tried per iteration before giving up.
TRIES = 8


@dataclass
class LMResult:
    """What :func:`levenberg_marquardt` ends with."""

    #: The model's state at the end (whatever the model's step function returns).
    state: Any
    #: Its cost.
    cost: float
    #: Iterations (linearisations) run.
    iterations: int
    #: Cost evaluations of trial steps.
    evaluations: int
    #: Why it stopped: "no_decrease", "converged", "small_step" or "max_iter".
    reason: str
    #: The damping at the end (to warm-start a following call).
    lam: float


def levenberg_marquardt(state: Any, cost: Callable[[Any], float],
                        linearise: Callable[[Any], Callable[[float], Optional[tuple]]], *,
                        max_iter: int, lam: float = 1e-3, rel_tol: float = 0.0,
                        lam_min: float = 1e-9, tries: int = TRIES,
                        c0: Optional[float] = None) -> LMResult:
    """Minimise ``cost`` from ``state``.

    ``linearise(state)`` returns ``solve(lam)``, the damped step at that linearisation: it
    returns ``(new_state, negligible)`` (``negligible``: the step is too small to matter, so
    the iteration stops after it), or None when the damped system is singular (λ grows).
    ``tries``: dampings per iteration; ``c0``: the cost of ``state`` when the caller has it."""
    c = float(cost(state)) if c0 is None else float(c0)
    evaluations = 0
    reason = "max_iter"
    it = 0
    while it < max_iter:
        it += 1
        solve = linearise(state)
        accepted = None
        for _ in range(tries):
            out = solve(lam)
            if out is None:
                lam *= 10
                continue
            new, negligible = out
            c_new = float(cost(new))
            evaluations += 1
            if np.isfinite(c_new) and c_new < c:
                accepted = (new, c_new, negligible)
                break
            lam *= 10
        if accepted is None:
            reason = "no_decrease"
            break
        new, c_new, negligible = accepted
        rel = (c - c_new) / max(abs(c), 1e-300)
        state, c = new, c_new
        lam = max(lam / 10, lam_min)
        if negligible:
            reason = "small_step"
            break
        if rel < rel_tol:
            reason = "converged"
            break
    return LMResult(state=state, cost=c, iterations=it, evaluations=evaluations, reason=reason,
                    lam=lam)


class StateMemo:
    """``f(state)`` for a state (a tuple of arrays), kept for the last state seen.  The
    robot-noise models' variance components and their next round's first linearisation are at
    one state, and the Jacobian depends on the state only (the weights, which change with the
    scales, are applied after it).  A state is the same when it holds the same array objects
    (the models never change them in place)."""

    def __init__(self, f):
        self.f, self.state, self.value = f, None, None

    def __call__(self, state):
        if self.state is None or any(a is not b for a, b in zip(state, self.state)):
            self.state, self.value = tuple(state), self.f(state)
        return self.value

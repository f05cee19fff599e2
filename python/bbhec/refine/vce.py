"""Extrapolating the variance-component rounds of the robot-noise refinements to their fixed
point.

Each round of :mod:`bbhec.refine.viewnoise` and :mod:`bbhec.refine.tracksnoise` refits the
unknowns at the current scales (σ_r, σ_φ, σ_β) and re-estimates them
(:func:`bbhec.refine.viewnoise.variance_components`): a fixed-point iteration ``s ← F(s)``
that converges only linearly where a prior group is weakly determined by the data.  Measured on
kuka_1's tracks: σ_φ rose 5.7, 4.1, 3.2, 2.4, 1.7, 1.2 (× 1e-5 rad) in successive rounds, a
ratio of about 0.7, so the rounds stopped by the 2 % test with σ_φ 3 % short of its fixed point
(7.52e-4 against 7.73e-4 after 20 rounds) and X 0.0095° from the fixed point's (about half its
1-sigma).

SQUAREM's step (Varadhan & Roland, Scand. J. Stat. 2008, the squared extrapolation of EM
fixed points; Aitken's Δ² process where there is one scale) on the log-scales of three
successive plain rounds ``x0, x1 = F(x0), x2 = F(x1)`` (the first round's start, a guess,
is never one of them): ``r = x1 − x0``, ``v = x2 − 2 x1 + x0``, ``α = −|r| / |v|``, the jump
to ``x0 − 2 α r + α² v``.  Along one geometric mode of ratio ``q`` (``x_k = x* − q^k c``)
that is ``α = −1 / (1 − q)`` and the jump lands on ``x*`` exactly; one common α for all the
scales keeps coupled scales together (per-scale ratios, tried first, sent σ_β below its fixed
point while σ_φ rose, and the next round overshot).  Only where the rounds accelerate
(``α < −1``), with ``α`` at least ``−1 / (1 − Q_MAX)`` and every scale moved by at most a factor
:data:`MAX_JUMP`; the plain rounds that follow check the jump (one that overshoots is pulled
back by them like any other start).  Scales at their floors are left to the plain rounds.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["ScaleExtrapolation", "Q_MAX", "MAX_JUMP"]

#: The largest ratio of successive changes that is extrapolated in full (α ≥ −1 / (1 − Q_MAX)).
Q_MAX = 0.95
#: Largest factor by which one extrapolation moves a scale.
MAX_JUMP = 4.0


class ScaleExtrapolation:
    """The plain rounds' scales, and from every third one the extrapolated start of the next
    (module doc). ``floors``: per scale, the value at or below which it is not extrapolated."""

    def __init__(self, floors: tuple, extrapolated: tuple, skip: int = 1):
        self.floors = np.asarray(floors, dtype=float)
        self.which = np.zeros(self.floors.size, dtype=bool)
        self.which[list(extrapolated)] = True
        self.skip = skip
        self.history: list = []
        #: Extrapolations made (for the tests and the stats).
        self.jumps = 0

    def next(self, sigmas: tuple) -> tuple:
        """The scales to use next after a plain round gave ``sigmas``."""
        s = np.asarray(sigmas, dtype=float)
        if self.skip > 0:
            self.skip -= 1
            return tuple(float(v) for v in s)
        self.history.append(np.log(np.maximum(s, 1e-300)))
        if len(self.history) < 3:
            return tuple(float(v) for v in s)
        x0, x1, x2 = self.history[-3:]
        free = self.which & (s > 1.02 * self.floors)
        r = (x1 - x0)[free]
        v = (x2 - 2 * x1 + x0)[free]
        nv = float(np.linalg.norm(v))
        if nv == 0.0:
            return tuple(float(v) for v in s)
        alpha = max(-float(np.linalg.norm(r)) / nv, -1.0 / (1.0 - Q_MAX))
        if alpha >= -1.0:
            return tuple(float(v) for v in s)
        out = x2.copy()
        jump = x0[free] - 2 * alpha * r + alpha ** 2 * v - x2[free]
        out[free] = x2[free] + np.clip(jump, -math.log(MAX_JUMP), math.log(MAX_JUMP))
        self.jumps += 1
        self.history = [out]
        s[free] = np.maximum(np.exp(out[free]), self.floors[free])   # the others as given
        return tuple(float(v) for v in s)

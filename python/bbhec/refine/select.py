"""Which noise model the refinement uses: chosen by cross-validation over motions.

The errors-in-variables model (:mod:`bbhec.refine.viewnoise`, a pose error per view) is the
right model when the robot's reported poses carry errors that matter next to the image noise,
and a worse estimator when they do not: each view's pose may then move under a prior that the
data barely constrain, and X's translation loses the information the exact poses gave it.
Measured: on a rendered ROS bag with 0.0002° image noise the per-view model put X 6.5 mm off
the truth where the plain fit was within 2 mm; on kuka_1 and koide_calib_a it predicts held-out
motions better (README, "Refinement").  Real robots' poses do carry errors, so the per-view
model is the default among the pairwise models, and the data may reject it:

    for each of K folds of the views (every K-th view held out, with every motion that uses
    one of them):
        fit plain and view-noise on the other motions (both from the same start),
        score both on the held-out motions' correspondences
    reject view-noise when its score is worse by more than MARGIN on average over the folds
    and by more than Z_REJECT standard errors of that average (a one-sided test)

Views, not motions, are held out: a calibration is used at robot poses it has not seen, and a
motion held out while its two views stay in training motions is predicted best by the fit that
bends X towards those views' reported poses, the plain one, whatever the robot's noise.
Measured with motion folds: natural features of koide_calib_a paired with each view's 3
nearest views (``bbhec match`` default) chose the plain fit (held out 7.7 % better, 2.6 SE),
whose X is 1.02° / 10.0 mm from the refined 2D-2D X of the set's board corners, where
tracks-view-noise is 0.13° / 2.6 mm; with view folds it is chosen (8 % better held out).  Other
choices: the same on kuka_1, koide_calib_a, CS_synthetic_1 and _3, the rendered ROS bag and
koide's consecutive pairs; CS_synthetic_2 now keeps tracks-view-noise (held out 47 % worse,
1.5 SE, where motion folds rejected it at 2.3 SE): 0.0078° / 3.0 mm from X_true against the
plain fit's 0.0227° / 2.8 mm.

Where the observations form tracks (the same feature in more than two views,
:func:`bbhec.refine.tracks.has_tracks`), the robot-noise candidate is the tracks model with
per-view pose errors (:mod:`bbhec.refine.tracksnoise`, ``"tracks-view-noise"``) instead of
the pairwise one, tested against the plain fit the same way: it uses each point's agreement
across all its views and corrects the robot's poses.  Measured: 5-fold held-out RMS
koide_calib_a 0.247° (pairwise view-noise 0.297°, X_reference 0.254°), kuka_1 0.0278°
(0.0288°, 0.0293°); on synthetic chains with robot noise 0.05° / 0.5 mm 0.071° / 0.83 mm from
the truth (pairwise view-noise 0.178° / 1.46 mm), without robot noise 0.020° / 0.32 mm (0.045° /
0.33 mm).  The tracks model alone (poses exact, ``"tracks"``) is not a candidate: on a noisy
robot it is far from the truth (0.61° on those chains) though it scores well held out.

The score is the robust (Cauchy, scale ``loss_scale`` × the plain fit's residual sigma) mean of
the held-out first-order angular residuals (:mod:`bbhec.refine.residuals`) at the robot's
reported poses.  A test, not "the lower score wins": with 15-20 motions of a noisy robot the
fold scores scatter so much that the lower mean picked the plain fit on folds of koide_calib_a
whose own held-out motions the per-view model predicted far better.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .lsq import refine, robust_cost
from .posenoise import MIN_MOTIONS as EIV_MIN_MOTIONS
from .residuals import residuals_for
from .tracks import has_tracks
from .tracksnoise import refine_tracks_view_noise
from .viewnoise import refine_view_noise

__all__ = ["ModelChoice", "choose_model", "fold_workers", "MIN_MOTIONS",
           "robot_noise_candidate", "unresolved_choice"]

#: Fewer motions than this: no cross-validation (too few to hold any out); plain is used.
MIN_MOTIONS = 6
#: The robot-noise model is rejected only when its held-out score is worse than the plain
#: fit's by more than this fraction on average over the folds ...
MARGIN = 0.01
#: ... and by more than this many standard errors of that average (a one-sided z-test).
Z_REJECT = 2.0
#: Most folds fitted at once (threads; measured on 2 cores only) ...
FOLD_THREADS = 2
#: ... on problems of at least this many correspondences: on fewer the fits are Python-bound
#: and two threads only contend for the GIL (the README sample, 180: refinement 3.7-4.2 s one
#: fold at a time, 4.2-5.1 s two).
FOLD_THREADS_MIN_CORRESPONDENCES = 1000


@dataclass
class ModelChoice:
    """The outcome of :func:`choose_model`."""

    #: "view-noise", "tracks-view-noise" (where there are tracks) or "plain".
    chosen: str
    #: Pooled held-out score per model (mean robust cost per held-out correspondence).
    scores: dict = field(default_factory=dict)
    folds: int = 0
    #: Why no cross-validation ran (too few motions), else None.
    note: Optional[str] = None
    #: Mean over the folds of (robot-noise model − plain) / plain held-out score, and its
    #: standard error.
    relative_difference: float = float("nan")
    standard_error: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {"chosen": self.chosen, "held_out_scores": dict(self.scores),
                "folds": int(self.folds), "note": self.note,
                "relative_difference": self.relative_difference,
                "standard_error": self.standard_error,
                "method": ("view-fold cross-validation of plain vs " + (
                    "tracks-view-noise" if "tracks-view-noise" in self.scores else "view-noise")
                    if self.scores else "no cross-validation (note says why)")}


def choose_model(problem, X0: np.ndarray, mask: np.ndarray, *, loss: str, folds: int = 5,
                 loss_scale: float = 2.0, score_loss: str = "cauchy",
                 threads: int = 0, base=None) -> ModelChoice:
    """Cross-validate the plain and the view-noise refinement over view folds (module doc);
    ``threads`` folds at a time, at most :data:`FOLD_THREADS` (0: that many, or the cores if
    fewer), one on small problems. The answer does not depend on it.

    ``base``: the plain refinement on ``mask`` whose X is ``X0``, where the caller has it
    (else it is fitted here from ``X0``)."""
    mask = np.asarray(mask, dtype=bool)
    motions = np.unique(problem.pair_index[mask])
    if motions.size < MIN_MOTIONS:
        return ModelChoice(chosen="plain", note=f"{motions.size} motions: too few to "
                           f"cross-validate (at least {MIN_MOTIONS}); plain fit")
    pairs = np.asarray(problem.pairs, dtype=np.int64)
    views = np.unique(pairs[motions])
    K = int(min(folds, views.size))
    eiv_name, eiv_fit = robot_noise_candidate(problem, mask)
    if base is None:
        base = refine(problem, X0, mask, loss=loss)
    f_scale = max(loss_scale * base.sigma_rad, 1e-12)   # the plain fit's residual sigma

    def score(X, test):
        res = residuals_for(problem, X, test)
        r, ok = res.at(res.R0, res.t0)
        return robust_cost(r[ok], score_loss, f_scale) / max(int(ok.sum()), 1)

    def fold(k):
        # Views held out, with every motion that uses one (module doc).
        held = np.flatnonzero(np.isin(pairs, views[k::K]).any(axis=1))
        test = mask & np.isin(problem.pair_index, held)
        train = mask & ~test
        if not test.any() or np.unique(problem.pair_index[train]).size < EIV_MIN_MOTIONS:
            return None
        plain = refine(problem, base.X, train, loss=loss)
        eiv = eiv_fit(problem, plain.X, train)
        return [score(plain.X, test), score(eiv.X, test)]

    # The folds are independent: two at a time (numpy releases the GIL in its loops; the same
    # scores, kuka_1 17.0-20.5 s against 26.5-29.0 s one at a time, koide_calib_a 3.1-4.0 s
    # against 3.9-4.6 s), BLAS on one thread for the whole section (the fits' own limits then
    # nest inside it, and restore it in any order).
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        ex = ThreadPoolExecutor(fold_workers(threads, int(mask.sum())))
        try:
            per_fold = [f for f in ex.map(fold, range(K)) if f is not None]
        finally:
            # On Ctrl-C the folds not started are dropped (at most the running ones finish).
            ex.shutdown(wait=True, cancel_futures=True)
    if len(per_fold) < 2:
        return ModelChoice(chosen=eiv_name, folds=len(per_fold),
                           note="too few folds to test the robot-noise model; kept")
    a = np.asarray(per_fold)
    scores = {"plain": float(a[:, 0].mean()), eiv_name: float(a[:, 1].mean())}
    mean, se = _worse_by(a[:, 1], a[:, 0])
    rejected = mean > MARGIN and mean > Z_REJECT * se
    return ModelChoice(chosen="plain" if rejected else eiv_name, scores=scores,
                       folds=len(per_fold), relative_difference=mean, standard_error=se)


def fold_workers(threads: int, n_corr: int) -> int:
    """Refits of a robot-noise model on ``n_corr`` correspondences run at once (the model
    choice's folds, the jackknife's blocks): ``threads`` (0: the cores), at most
    :data:`FOLD_THREADS`, one below :data:`FOLD_THREADS_MIN_CORRESPONDENCES`."""
    if n_corr < FOLD_THREADS_MIN_CORRESPONDENCES:
        return 1
    return min(threads or (os.cpu_count() or 1), FOLD_THREADS)


def robot_noise_candidate(problem, mask: np.ndarray):
    """(name, fit) of the robot-noise model that :func:`choose_model` tests against the plain
    fit: the tracks model with per-view pose errors where features are seen in more than two
    views, else the pairwise per-view model."""
    if has_tracks(problem, mask):
        return "tracks-view-noise", refine_tracks_view_noise
    return "view-noise", refine_view_noise


def unresolved_choice(name: str) -> ModelChoice:
    """The choice where the robot-noise fit on all the data resolves neither part of the
    robot's errors (both sigmas at their floors, :func:`bbhec.refine.viewnoise.
    variance_components`): that fit is then the plain fit with its poses held, so the two
    candidates are one and there is nothing to cross-validate."""
    return ModelChoice(chosen=name, note="the robot's pose errors are not resolved by the data "
                       f"(rotation and translation sigmas at their floors): the {name} fit is "
                       "the plain fit, no cross-validation")


def _worse_by(candidate: np.ndarray, baseline: np.ndarray) -> tuple[float, float]:
    """Mean over the folds of (candidate − baseline) / baseline (folds differ in scale) and its
    standard error."""
    d = (candidate - baseline) / np.maximum(baseline, 1e-300)
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d)))

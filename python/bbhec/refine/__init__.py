"""Statistical refinement of the certified L∞ optimum and its uncertainty (issue 9 items 3-4).

* :mod:`.residuals`: the smooth first-order angular error and its Jacobian;
* :mod:`.lsq`: robust least squares over the inliers, started at the L∞ optimum;
* :mod:`.posenoise`: the same with a correction of every motion's robot pose (errors in
  variables), whose prior scale is estimated from the data;
* :mod:`.viewnoise`: the same with a correction of every view's robot pose (a motion is made
  of two of them), the prior scales estimated likewise;
* :mod:`.tracks`: bundle adjustment of X and the scene points over every view that sees them,
  where the observations form tracks; :mod:`.tracksnoise`: the same with each view's robot-pose
  error;
* :mod:`.select`: which of these models the data support (cross-validation over motions);
* :mod:`.lm`: the Levenberg–Marquardt damping loop the robot-noise models (and the board
  bundle) share, each with its own step solver;
* :mod:`.uncertainty`: 1-sigma of X, the weakest direction and the next motion to take.
"""
from .lsq import LOSSES, Refinement, refine
from .posenoise import PoseNoiseRefinement, refine_pose_noise
from .residuals import Residuals
from .tracks import TracksRefinement, refine_tracks
from .tracksnoise import refine_tracks_view_noise
from .viewnoise import refine_view_noise
from .uncertainty import Uncertainty, uncertainty

__all__ = ["LOSSES", "Refinement", "refine", "PoseNoiseRefinement", "refine_pose_noise",
           "refine_view_noise", "refine_tracks", "TracksRefinement",
           "refine_tracks_view_noise", "Residuals", "Uncertainty", "uncertainty"]

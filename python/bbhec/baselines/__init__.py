"""Baselines: other hand-eye methods run on bbhec's input and scored like bbhec (``bbhec compare``).

Modules, one per family, none importing another except :mod:`.compare`, which runs them all:

* :mod:`.opencv`: OpenCV's ``calibrateHandEye`` (Tsai, Park, Horaud, Andreff, Daniilidis) and
  ``calibrateRobotWorldHandEye`` (Shah, Li) on board poses from ``cv2.solvePnP``;
* :mod:`.scoring`: the common scores (exact angular errors on the 2D-2D correspondences, board
  reprojection through X and Z, the board pose Z from X and the PnP poses, errors to X_true);
* :mod:`.compare`: :func:`compare`, which runs every method and bbhec's solve and scores them.
"""
from __future__ import annotations

from . import opencv, scoring
from .compare import CompareResult, MethodResult, compare

__all__ = ["compare", "CompareResult", "MethodResult", "opencv", "scoring"]

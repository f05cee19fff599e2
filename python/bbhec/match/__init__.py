"""Correspondences from images for bbhec (``bbhec match``): natural features or a board.

OpenCV is needed only here (extra ``bbhec[vision]``) and is imported lazily, so importing this
package works without it; calls that need it raise :class:`MissingOpenCV` with the one-line
install hint.

    from bbhec.match import match_images, MatchOptions
    res = match_images("imgs/", "poses.csv", "camera.yaml", MatchOptions(board="chessboard:9x6"))
    res.save("corr.npz"); print(res.summary_table())
"""
from __future__ import annotations

from ._common import OPENCV_MESSAGE, InputError, MissingOpenCV, require_cv2
from .camera import Camera, load_camera
from .pipeline import MatchFailed, MatchOptions, MatchResult, PairReport, list_images, match_images
from .poses import POSE_FORMATS, load_poses

__all__ = [
    "Camera",
    "InputError",
    "MatchFailed",
    "MatchOptions",
    "MatchResult",
    "MissingOpenCV",
    "OPENCV_MESSAGE",
    "POSE_FORMATS",
    "PairReport",
    "list_images",
    "load_camera",
    "load_poses",
    "match_images",
    "require_cv2",
]

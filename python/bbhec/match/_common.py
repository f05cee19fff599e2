"""Shared helpers of ``bbhec.match``: the input error type and the lazy OpenCV import."""
from __future__ import annotations

import importlib

__all__ = ["InputError", "MissingOpenCV", "OPENCV_MESSAGE", "require_cv2"]

try:  # the package-wide error type (exit code 3 in the CLI)
    from bbhec.errors import InputError
except ImportError:  # pragma: no cover - only while bbhec.errors does not exist

    class InputError(ValueError):  # type: ignore[no-redef]
        """Bad input to ``bbhec match``: one clear line naming the file/flag and the fault."""

        def __init__(self, message: str, key=None):
            super().__init__(message)
            self.key = key


#: The one line printed when OpenCV is missing.
OPENCV_MESSAGE = "bbhec match needs OpenCV: pip install 'bbhec[vision]'"


class MissingOpenCV(ImportError):
    """OpenCV (``cv2``) is not importable; the message says how to install it."""


def require_cv2():
    """Import ``cv2`` lazily (OpenCV is a dependency of ``bbhec match`` only)."""
    try:
        return importlib.import_module("cv2")
    except ImportError:
        raise MissingOpenCV(OPENCV_MESSAGE) from None

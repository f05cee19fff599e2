"""Exceptions raised by bbhec."""
from __future__ import annotations

from typing import Optional

__all__ = ["InputError", "UsageError"]


class InputError(ValueError):
    """Bad input: a corr.npz file, an in-memory problem, an option or a transform.

    The message is one line that names the offending key (or option) and what is wrong with
    it, e.g. ``corr.npz: 'pairs': pairs[3] = (2, 9) references view 9, but
    T_base_gripper has 8 views (0..7)``.  The key is also available as :attr:`key` (``None``
    when the fault is not tied to one key, e.g. an unreadable file).
    """

    def __init__(self, message: str, key: Optional[str] = None):
        super().__init__(message)
        self.key = key


class UsageError(Exception):
    """A command-line usage fault (bad option value, unwritable output path): exit code 2."""

"""Shared fixtures.

* ``shared_data``: the real data sets in ``../shared/data`` relative to the repository root
  (override with env ``BBHEC_SHARED_DATA``).  Skipped with a reason when absent, except when
  ``CI=true``, where a missing folder fails the test.
* ``core``: the compiled extension ``bbhec._core``.  Same policy: skipped when it is not built
  (local development before the Rust build), a failure in CI.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
IN_CI = os.environ.get("CI", "").strip().lower() == "true"
SHARED_DATA = Path(os.environ.get("BBHEC_SHARED_DATA", REPO.parent / "shared" / "data"))

sys.path.insert(0, str(Path(__file__).resolve().parent))  # for result_schema.py


def _missing(reason: str):
    if IN_CI:
        pytest.fail(f"{reason} (CI=true: required)", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Folder of the real corr.npz sets (see /work/shared/data/README.md)."""
    if not SHARED_DATA.is_dir() or not any(SHARED_DATA.glob("*.npz")):
        _missing(f"real data folder {SHARED_DATA} is absent (it lives outside the repository, "
                 "at ../shared/data relative to the repository root)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def core():
    """The compiled Rust extension bbhec._core."""
    try:
        import bbhec._core as c
    except ImportError as exc:
        _missing(f"bbhec._core (the compiled Rust extension) is not built: {exc}")
    return c


@pytest.fixture()
def cli(capsys):
    """Run the CLI in-process: ``cli(*argv) -> (exit_code, stdout, stderr)``."""
    from bbhec.cli import main

    def run(*argv):
        code = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return code, out, err

    return run

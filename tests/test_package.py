"""The installed package: exports, version, entry points; in CI, that the installed copy
(with the compiled extension) is the one under test."""
from __future__ import annotations

import importlib.metadata
import sys
from pathlib import Path

import pytest

import bbhec
from conftest import IN_CI, REPO


def test_exports():
    for name in ("load_corr", "solve", "evaluate", "Options", "Solution", "Problem", "__version__",
                 "InputError"):
        assert hasattr(bbhec, name), name
    assert issubclass(bbhec.InputError, ValueError)


def test_version_matches_pyproject():
    tomllib = pytest.importorskip("tomllib")
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert bbhec.__version__ == meta["project"]["version"]


def test_import_does_not_load_the_extension():
    """Importing bbhec (validation, synth, CLI parsing) must not need the compiled core."""
    import subprocess

    code = ("import sys, bbhec, bbhec.cli, bbhec.synth, bbhec.commands.solve; "
            "sys.exit(1 if 'bbhec._core' in sys.modules else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.skipif(not IN_CI, reason="only meaningful for the installed package (CI=true)")
def test_ci_tests_the_installed_package(core):
    src = (REPO / "python").resolve()
    here = Path(bbhec.__file__).resolve()
    assert src not in here.parents, f"bbhec imported from the source tree {here}, not the install"
    dist = importlib.metadata.distribution("bbhec")
    assert dist.version == bbhec.__version__
    eps = [ep for ep in dist.entry_points if ep.group == "console_scripts" and ep.name == "bbhec"]
    assert eps and eps[0].value == "bbhec.cli:main"
    assert Path(core.__file__).resolve().parent == here.parent

"""Progress display: plain periodic lines, tqdm bar, quiet."""
from __future__ import annotations

import io
import math

import pytest

from bbhec.progress import Progress, format_update

U = {"upper_bound": math.radians(0.02), "lower_bound": math.radians(0.01), "gap": math.radians(0.01),
     "cubes_visited": 1234, "cubes_pruned": 1000, "frontier": 56, "depth": 7, "elapsed_s": 1.5}


def test_format_update_in_degrees():
    s = format_update(U)
    assert s == "UB 0.02° LB 0.01° gap 0.01° cubes 1234 (frontier 56) 823 cubes/s 1.5 s"
    assert "cubes/s" not in format_update(dict(U, elapsed_s=0.0))
    assert "50 cubes/s" in format_update(dict(U, cubes_per_s=50.0))
    assert "inf" in format_update(dict(U, upper_bound=float("inf")))


def test_plain_lines_are_periodic():
    buf = io.StringIO()
    p = Progress(stream=buf, use_tqdm=False, interval=3600.0)
    for _ in range(5):
        p(U)
    p.close()
    lines = buf.getvalue().splitlines()
    assert lines == ["bbhec: " + format_update(U)]  # one line per interval, not per update
    assert p.updates == 5 and not p.uses_tqdm


def test_plain_lines_show_the_recent_rate():
    buf = io.StringIO()
    p = Progress(stream=buf, use_tqdm=False, interval=0.0)
    p(U)
    p(dict(U, cubes_visited=3234, elapsed_s=2.5, lower_bound=math.radians(0.015)))
    lines = buf.getvalue().splitlines()
    assert "823 cubes/s" in lines[0]  # the average over the first 1.5 s
    assert "2000 cubes/s" in lines[1] and "LB 0.015°" in lines[1]  # over the last second


def test_plain_default_for_non_terminal():
    buf = io.StringIO()  # not a tty: no tqdm even when installed
    p = Progress(stream=buf, interval=0.0)
    p(U)
    p(U)
    assert not p.uses_tqdm and len(buf.getvalue().splitlines()) == 2


def test_quiet_prints_nothing():
    buf = io.StringIO()
    with Progress(quiet=True, stream=buf, use_tqdm=True) as p:
        p(U)
    assert buf.getvalue() == "" and p.updates == 1


def test_tqdm_bar_with_bounds_postfix():
    pytest.importorskip("tqdm")
    buf = io.StringIO()
    p = Progress(stream=buf, use_tqdm=True)
    assert p.uses_tqdm
    p(U)
    p(dict(U, cubes_visited=2000))
    p._bar.refresh()
    text = buf.getvalue()
    assert "UB 0.02°" in text and "LB 0.01°" in text and "gap 0.01°" in text and "2000" in text
    p.close()

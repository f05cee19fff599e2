"""examples/bench_refine.py: times the refinement's stages, records their X, and compares them
with an earlier run (the same code: no difference)."""
from __future__ import annotations

import json
import runpy
from pathlib import Path

import bbhec

from test_refine_tracks import chain_problem

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "bench_refine.py"


def test_bench_refine_times_every_stage_and_compares(tmp_path, capsys):
    path = tmp_path / "chain.npz"
    p = chain_problem(2, views=8, robot_deg=0.05, robot_m=0.0005)
    bbhec.io.save_corr(path, **{k: v for k, v in p.to_arrays().items() if v is not None})
    main = runpy.run_path(str(SCRIPT))["main"]
    first = tmp_path / "a.json"
    quick = ["--repeat", "1", "--tol", "0.3", "--time-limit", "1"]
    main([str(path), *quick, "--json", str(first)])
    report = json.loads(first.read_text())[str(path)]
    assert report["candidate"] == "tracks-view-noise"
    assert set(report["median_s"]) == {"plain", "tracks-view-noise", "choice"}
    assert all(t > 0 for t in report["median_s"].values()) and report["iterations"] > 0
    capsys.readouterr()
    main([str(path), *quick, "--compare", str(first)])
    row = capsys.readouterr().out.splitlines()[1]
    assert row.split()[0] == "chain" and row.split()[-3:] == ["0.0e+00", "/", "0.0e+00"], row

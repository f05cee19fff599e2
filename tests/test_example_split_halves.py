"""examples/split_halves.py: the same-rig repeatability stand-in runs on a board file and
reports bbhec's and OpenCV's halves."""
from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pytest

from bbhec.board import from_views, synthetic_views

pytest.importorskip("cv2", reason="the split needs OpenCV for PnP")
SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "split_halves.py"


def test_split_halves_reports_every_method(tmp_path, capsys):
    path = tmp_path / "board.npz"
    np.savez(path, **from_views(synthetic_views(seed=3, views=12, noise_px=0.2,
                                                pose_noise_deg=0.02, pose_noise_m=0.0002)))
    ns = runpy.run_path(str(SCRIPT))
    ns["main"]([str(path)])
    out = capsys.readouterr().out
    lines = {ln.split()[0]: ln for ln in out.splitlines()[1:]}
    assert {"bbhec", "opencv_daniilidis", "opencv_park"} <= set(lines), out
    # Two halves of a good synthetic rig agree within a few hundredths of a degree.
    mean_rot = float(lines["bbhec"].split("mean")[1].split("/")[0])
    assert 0 < mean_rot < 0.1, lines["bbhec"]
    # The stated 1-sigma is checked on the same splits: z² under the stated covariance is
    # never above the model's (the jackknife only widens it), both finite.
    chk = lines["1-sigma-check"]
    nums = [float(x) for x in chk.split("stated")[1].replace("rotation", " ").replace(
        "translation;", " ").replace("the model's alone", " ").replace("/", " ").split()]
    assert len(nums) == 4 and all(np.isfinite(nums)), chk
    assert nums[0] <= nums[2] + 1e-9 and nums[1] <= nums[3] + 1e-9, chk


def test_random_splits_pair_every_method_with_bbhec(tmp_path, capsys):
    path = tmp_path / "board.npz"
    np.savez(path, **from_views(synthetic_views(seed=4, views=10, noise_px=0.2,
                                                pose_noise_deg=0.02, pose_noise_m=0.0002)))
    ns = runpy.run_path(str(SCRIPT))
    splits = ns["random_splits"](10, 3)
    assert len(splits) == 3 and all(k.sum() == 5 for k in splits.values())
    # Seeded: the same halves on a rerun.
    again = ns["random_splits"](10, 3)
    assert all((splits[k] == again[k]).all() for k in splits)
    ns["main"]([str(path)], random=3)
    out = capsys.readouterr().out
    assert "3 random splits" in out, out
    lines = {ln.split()[0]: ln for ln in out.splitlines()[1:]}
    assert "vs bbhec" not in lines["bbhec"]
    assert "vs bbhec" in lines["opencv_daniilidis"], out


def test_block_splits_are_runs_of_consecutive_views(tmp_path, capsys):
    ns = runpy.run_path(str(SCRIPT))
    v = np.arange(12)
    masks = {name: rule(v) for name, rule in ns["BLOCK_SPLITS"].items()}
    assert masks["halves"].tolist() == [True] * 6 + [False] * 6
    assert masks["blocks4"].tolist() == [True] * 4 + [False] * 4 + [True] * 4
    assert masks["blocks3"].tolist() == ([True] * 3 + [False] * 3) * 2
    path = tmp_path / "board.npz"
    np.savez(path, **from_views(synthetic_views(seed=5, views=12, noise_px=0.2,
                                                pose_noise_deg=0.02, pose_noise_m=0.0002)))
    ns["main"]([str(path)], blocks=True)
    out = capsys.readouterr().out
    assert "splits halves, blocks5, blocks4, blocks3" in out, out
    lines = {ln.split()[0]: ln for ln in out.splitlines()[1:]}
    assert "vs bbhec" in lines["opencv_park"] and "vs bbhec" not in lines["bbhec"], out

"""``bbhec synth``: write a synthetic corr.npz with ground truth ``X_true``."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UsageError

HELP = "write a synthetic corr.npz (random scene, robot poses, X_true)"


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..cli import add_verbosity

    p = subparsers.add_parser(
        "synth", help=HELP, description=HELP + ". Deterministic from --seed. Cameras look at a "
        "random scene from 1.5-2 units; consecutive views differ by 20-60 degree rotations.")
    p.add_argument("--out", required=True, metavar="CORR.npz", help="output file (written atomically)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--motions", type=int, default=6, help="number of motions M (default 6)")
    p.add_argument("--points", type=int, default=50, help="correspondences per motion (default 50)")
    p.add_argument("--noise-px", type=float, default=0.0,
                   help="Gaussian pixel noise, std per coordinate at --focal-px (default 0)")
    p.add_argument("--outliers", type=float, default=0.0,
                   help="fraction of correspondences replaced by random points (default 0); "
                        "the file then holds inlier_threshold_deg = 4 x max(noise, 0.05 px) / "
                        "focal, at which bbhec solve removes them by default")
    p.add_argument("--setup", choices=("eye-in-hand", "eye-to-hand"), default="eye-in-hand")
    p.add_argument("--focal-px", type=float, default=800.0, help="focal length in pixels (default 800)")
    p.add_argument("--pairs", choices=("consecutive", "all"), default="consecutive",
                   help="which views form the motions (default consecutive)")
    form = p.add_mutually_exclusive_group()
    form.add_argument("--pixels", action="store_true",
                      help="write pixel coordinates with K and OpenCV distortion (default: "
                           "normalised image coordinates)")
    form.add_argument("--rays", action="store_true", help="write (N, 3) unit rays")
    p.add_argument("--with-R-cam-rel", action="store_true", dest="with_R_cam_rel",
                   help="also write the exact relative camera rotations R_cam_rel")
    add_verbosity(p)
    return p


def run(args) -> int:
    from ..synth import write_corr

    out = Path(args.out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"--out {out}: folder {parent} does not exist")
    try:
        arrays = write_corr(out, seed=args.seed, motions=args.motions, points=args.points,
                            noise_px=args.noise_px, outliers=args.outliers, focal_px=args.focal_px,
                            setup=args.setup, pairs=args.pairs, pixels=args.pixels, rays=args.rays,
                            with_R_cam_rel=args.with_R_cam_rel)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    if not getattr(args, "quiet", False):
        V = arrays["T_base_gripper"].shape[0]
        M = arrays["pairs"].shape[0]
        N = arrays["pair_index"].shape[0]
        kind = "pixels (K, dist)" if args.pixels else ("rays" if args.rays else "normalised coordinates")
        print(f"wrote {out}: {args.setup}, {V} views, {M} motions, {N} correspondences as {kind}, "
              f"noise {args.noise_px} px at f = {args.focal_px} px, "
              f"{arrays['outlier_index'].size} outliers, seed {args.seed}"
              + (", with R_cam_rel" if args.with_R_cam_rel else "")
              + (f", inlier_threshold_deg {float(arrays['inlier_threshold_deg']):.3g}"
                 if "inlier_threshold_deg" in arrays else ""))
    return 0

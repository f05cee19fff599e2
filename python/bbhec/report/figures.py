"""The report's figures (matplotlib through the ``[plot]`` extra, drawn by the Agg canvas).

Every function takes plain arrays / result.json pieces and returns a matplotlib ``Figure``;
:func:`png_data_uri` turns one into an inline ``data:image/png;base64,...`` so
the HTML page needs no other file and no network.  Angles are degrees unless a name says
``_rad``.
"""
from __future__ import annotations

import base64
import io
import math
from typing import Any, Optional, Sequence

import numpy as np

__all__ = ["require_matplotlib", "png_bytes", "png_data_uri", "bounds", "error_histogram", "per_motion_box",
           "per_motion_bars", "image_residuals", "frames_3d", "uncertainty_bars",
           "image_plane_residuals", "per_view_reprojection"]

#: Colours: upper bound / errors, lower bound, outliers, threshold.
C_U, C_L, C_OUT, C_THR = "#1f77b4", "#2ca02c", "#d62728", "#ff7f0e"


def require_matplotlib():
    """matplotlib's ``Figure`` class; ImportError naming the extra when matplotlib is absent.

    Figures are made without pyplot (no global state, no backend switch: a notebook keeps its
    own backend) and saved through the Agg canvas."""
    try:
        from matplotlib.figure import Figure
        import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
    except ImportError as exc:
        raise ImportError("the report's figures need matplotlib: pip install 'bbhec[plot]' "
                          f"(or pip install matplotlib) [{exc}]") from exc
    return Figure


def png_bytes(fig, dpi: int = 100) -> bytes:
    """The figure as PNG bytes (Agg)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def png_data_uri(fig, dpi: int = 100) -> str:
    """The figure as a ``data:image/png;base64,...`` URI."""
    return "data:image/png;base64," + base64.b64encode(png_bytes(fig, dpi)).decode("ascii")


def _fig(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = require_matplotlib()(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def _finite(values: Sequence[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


# -- the bounds against time ---------------------------------------------------------------------
def bounds(trajectory: Optional[dict], error_deg: float, lower_bound_deg: float,
           size: tuple[float, float] = (7.0, 3.2)):
    """Upper bound U and certified lower bound L of the search against time (result.json
    ``stats.trajectory``), each search of the solve in its own shade, the outlier rounds as
    ticks, the reported error and the final bound as dashed lines."""
    fig = _fig(*size)
    ax = fig.add_subplot(111)
    if trajectory and trajectory.get("t_s"):
        t = _finite(trajectory["t_s"])
        U = _finite(trajectory["upper_bound_deg"])
        L = _finite(trajectory["lower_bound_deg"])
        search = np.asarray(trajectory.get("search", [0] * t.size), dtype=int)
        if t.size and t[0] > 0.02 * max(float(t[-1]), 1e-9):
            ax.axvspan(0.0, t[0], color="0.85", alpha=0.5,
                       label="before the search (presolve, outlier rounds)")
        for k in np.unique(search):
            m = search == k
            last = k == search.max()
            ax.step(t[m], U[m], where="post", color=C_U, alpha=1.0 if last else 0.45,
                    label="upper bound U" if last else None)
            ax.step(t[m], L[m], where="post", color=C_L, alpha=1.0 if last else 0.45,
                    label="certified lower bound L" if last else None)
            if last:
                ax.fill_between(t[m], L[m], U[m], step="post", color=C_U, alpha=0.08)
        for te, _msg in trajectory.get("events", []):
            ax.axvline(float(te), color="0.6", lw=0.8, ls=":")
        if trajectory.get("events"):
            ax.plot([], [], color="0.6", lw=0.8, ls=":", label="outlier round")
        ax.set_xlabel("time since the solve started [s]")
        ax.set_xlim(left=0)
    else:
        ax.text(0.5, 0.5, "no trajectory in this result.json\n(written by an older bbhec)",
                ha="center", va="center", transform=ax.transAxes, color="0.4")
        ax.set_xticks([])
    ax.axhline(error_deg, color=C_U, ls="--", lw=0.9, label=f"reported error {error_deg:.4g}°")
    ax.axhline(lower_bound_deg, color=C_L, ls="--", lw=0.9,
               label=f"final bound {lower_bound_deg:.4g}°")
    ax.set_ylabel("max angular error [deg]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title("Bounds during the search")
    return fig


# -- errors --------------------------------------------------------------------------------------
def error_histogram(errors_deg: np.ndarray, inliers: Optional[np.ndarray] = None,
                    threshold_deg: Optional[float] = None, error_deg: Optional[float] = None,
                    size: tuple[float, float] = (7.0, 3.2)):
    """Histogram of the per-correspondence errors: inliers, the removed outliers stacked in red,
    the inlier threshold and the max error over the inliers as vertical lines."""
    e = np.asarray(errors_deg, dtype=float)
    keep = np.ones(e.size, bool) if inliers is None else np.asarray(inliers, bool)
    fig = _fig(*size)
    ax = fig.add_subplot(111)
    top = _error_axis_top(e, keep, threshold_deg)
    bins = np.linspace(0.0, top, 60)
    out = e[~keep]
    beyond = int(np.sum(out > top))
    # Outliers far beyond the inliers go into the last bin, so the inliers keep the axis.
    data = [np.minimum(e[keep], top), np.minimum(out, top * (1 - 1e-9))]
    label = f"removed outliers ({out.size}"
    if beyond:
        label += f"; {beyond} beyond the axis, up to {float(out.max()):.3g}°, in the last bin"
    ax.hist(data, bins=bins, stacked=True, color=[C_U, C_OUT],
            label=[f"inliers ({int(keep.sum())})", label + ")"])
    if threshold_deg is not None:
        ax.axvline(threshold_deg, color=C_THR, lw=1.5, label=f"inlier threshold {threshold_deg:.3g}°")
    if error_deg is not None:
        ax.axvline(error_deg, color="k", ls="--", lw=0.9, label=f"max over inliers {error_deg:.4g}°")
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlabel("angular error [deg]")
    ax.set_ylabel("correspondences")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Errors of every correspondence at X")
    return fig


def _error_axis_top(e: np.ndarray, keep: np.ndarray, threshold_deg: Optional[float]) -> float:
    """The error axis' end: every error when the outliers are near, else the inliers and the
    threshold with some room (far outliers would squash the inliers into one bin)."""
    inl = float(np.max(e[keep], initial=0.0))
    near = max(inl, float(threshold_deg or 0.0)) * 1.5 or 1.0
    allmax = float(np.max(e, initial=0.0))
    return allmax * 1.02 if allmax <= near else near


def per_motion_box(errors_deg: np.ndarray, pair_index: np.ndarray, n_motions: int,
                   inliers: Optional[np.ndarray] = None, pairs: Optional[np.ndarray] = None,
                   size: Optional[tuple[float, float]] = None):
    """A box plot of the inlier errors of each motion, the outliers as red crosses."""
    e = np.asarray(errors_deg, dtype=float)
    keep = np.ones(e.size, bool) if inliers is None else np.asarray(inliers, bool)
    fig = _fig(*(size or (max(5.0, min(14.0, 0.38 * n_motions + 2.0)), 3.4)))
    ax = fig.add_subplot(111)
    groups = [e[(pair_index == k) & keep] for k in range(n_motions)]
    ax.boxplot([g if g.size else [np.nan] for g in groups], positions=np.arange(n_motions),
               widths=0.6, showfliers=True,
               flierprops=dict(marker=".", markersize=3, markeredgecolor=C_U, alpha=0.6))
    out = ~keep
    top = _error_axis_top(e, keep, None)
    if out.any():
        jitter = np.random.default_rng(0).uniform(-0.15, 0.15, out.sum())
        far = e[out] > top
        if (~far).any():
            ax.plot(pair_index[out][~far] + jitter[~far], e[out][~far], "x", color=C_OUT, ms=4,
                    label="removed outliers")
        if far.any():
            ax.plot(pair_index[out][far] + jitter[far], np.full(far.sum(), 0.97 * top), "^",
                    color=C_OUT, ms=4, label=f"removed outliers above the axis ({int(far.sum())}, "
                                             f"up to {float(e[out].max()):.3g}°)")
        ax.set_ylim(0, top)
        ax.legend(fontsize=8)
    labels = [str(k) if pairs is None else f"{k}\n({pairs[k][0]},{pairs[k][1]})"
              for k in range(n_motions)]
    ax.set_xticks(np.arange(n_motions))
    ax.set_xticklabels(labels, fontsize=7 if n_motions <= 16 else 6,
                       rotation=0 if n_motions <= 16 else 90)
    ax.set_xlabel("motion (views)")
    ax.set_ylabel("angular error [deg]")
    ax.grid(alpha=0.3, axis="y")
    ax.set_title("Errors per motion (inliers; box = quartiles, whiskers 1.5 IQR)")
    return fig


def per_motion_bars(rows: Sequence[dict], size: Optional[tuple[float, float]] = None):
    """Max and median error per motion from result.json ``per_motion`` rows (no corr file)."""
    n = len(rows)
    fig = _fig(*(size or (max(5.0, min(14.0, 0.38 * n + 2.0)), 3.2)))
    ax = fig.add_subplot(111)
    x = np.arange(n)
    mx = _finite([r.get("max_error_deg") for r in rows])
    md = _finite([r.get("median_error_deg") for r in rows])
    ax.bar(x - 0.2, mx, 0.4, color=C_U, label="max")
    ax.bar(x + 0.2, md, 0.4, color=C_L, label="median")
    ax.set_xticks(x)
    ax.set_xticklabels([str(k) for k in x], fontsize=7)
    ax.set_xlabel("motion")
    ax.set_ylabel("angular error [deg]")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    ax.set_title("Error per motion (inliers)")
    return fig


# -- residuals on the image plane ----------------------------------------------------------------
def image_residuals(rays_i: np.ndarray, rays_j: np.ndarray, motion: np.ndarray,
                    R_B: np.ndarray, t_B: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(N, 3) unit direction, in camera i, in which each ray ``rays_i`` must turn to reach the
    epipolar plane that X and the motion give ray ``rays_j`` (zero where the baseline vanishes).
    In the gripper-i frame (ALGORITHM.md §1): ``b = R x_i``, ``c = R_B R x_j``,
    ``tau = (R_B - I) t + t_B``; the plane through ``c`` and ``tau`` has normal ``n = tau x c``,
    and ``b`` turns along ``-(b.n) (n - (b.n) b)``."""
    R, t = X[:3, :3], X[:3, 3]
    RBc = R_B[motion]
    b = rays_i @ R.T
    c = np.einsum("nij,nj->ni", RBc, rays_j @ R.T)
    tau = np.einsum("nij,j->ni", RBc - np.eye(3), t) + t_B[motion]
    n = np.cross(tau, c)
    nn = np.linalg.norm(n, axis=1)
    n = n / np.maximum(nn, 1e-300)[:, None]
    s = np.sum(b * n, axis=1)
    d = -(s[:, None]) * (n - s[:, None] * b)
    dn = np.linalg.norm(d, axis=1)
    d = d / np.maximum(dn, 1e-300)[:, None]
    d[(nn < 1e-15) | (dn < 1e-15)] = 0.0
    return d @ R  # back to camera i: R^T d


def image_plane_residuals(rays_i: np.ndarray, rays_j: np.ndarray, motion: np.ndarray,
                          R_B: np.ndarray, t_B: np.ndarray, X: np.ndarray, errors_deg: np.ndarray,
                          inliers: Optional[np.ndarray] = None, K: Optional[np.ndarray] = None,
                          pairs: Optional[np.ndarray] = None, max_panels: int = 12,
                          cols: int = 4):
    """Small multiples, one per motion (the ``max_panels`` with the largest inlier error): each
    correspondence at its point in image i (undistorted pixels with K, else normalised
    coordinates) with an arrow along the turn toward its epipolar plane, of length
    proportional to its error (one scale for every panel, stated in the title); outliers red."""
    e = np.asarray(errors_deg, dtype=float)
    keep = np.ones(e.size, bool) if inliers is None else np.asarray(inliers, bool)
    M = int(R_B.shape[0])
    worst = np.array([np.max(e[(motion == k) & keep], initial=0.0) for k in range(M)])
    shown = np.sort(np.argsort(-worst, kind="stable")[:max_panels])
    d = image_residuals(rays_i, rays_j, motion, R_B, t_B, X)
    z = np.where(np.abs(rays_i[:, 2]) > 1e-9, rays_i[:, 2], np.nan)
    uv = rays_i[:, :2] / z[:, None]
    # The residual direction in the image: the image of a small turn of the ray along d.
    tip = rays_i + 1e-6 * d
    tz = np.where(np.abs(tip[:, 2]) > 1e-9, tip[:, 2], np.nan)
    duv = tip[:, :2] / tz[:, None] - uv
    duv /= np.maximum(np.linalg.norm(duv, axis=1), 1e-300)[:, None]
    unit = "normalised"
    if K is not None:
        uv = uv @ K[:2, :2].T + K[:2, 2]
        duv = duv @ K[:2, :2].T
        duv /= np.maximum(np.linalg.norm(duv, axis=1), 1e-300)[:, None]
        unit = "px"
    finite = np.all(np.isfinite(uv), axis=1)
    span = (np.nanpercentile(uv[finite], 98, axis=0) - np.nanpercentile(uv[finite], 2, axis=0)
            if finite.any() else np.ones(2))
    emax = float(np.max(e[keep], initial=0.0)) or 1.0
    scale = 0.12 * float(np.max(span)) / emax  # image units per degree
    rows = int(math.ceil(len(shown) / cols)) or 1
    ncols = min(cols, max(1, len(shown)))
    fig = _fig(3.0 * ncols, 2.7 * rows + 0.5)
    for p, k in enumerate(shown):
        ax = fig.add_subplot(rows, ncols, p + 1)
        m = (motion == k) & finite
        for sel, col in ((m & keep, C_U), (m & ~keep, C_OUT)):
            if not sel.any():
                continue
            ax.plot(uv[sel, 0], uv[sel, 1], ".", color=col, ms=2)
            L = (scale * e[sel])[:, None] * duv[sel]
            ax.quiver(uv[sel, 0], uv[sel, 1], L[:, 0], L[:, 1], angles="xy", scale_units="xy",
                      scale=1.0, color=col, width=0.006, headwidth=3, headlength=3)
        if K is None:
            ax.invert_yaxis()
            ax.set_aspect("equal", adjustable="datalim")
        else:  # the image (principal point at its centre), y down
            ax.set_xlim(0, 2 * K[0, 2])
            ax.set_ylim(2 * K[1, 2], 0)
            ax.set_aspect("equal", adjustable="box")
        lab = f"motion {k}" + ("" if pairs is None else f" ({pairs[k][0]}, {pairs[k][1]})")
        ax.set_title(f"{lab}: max {worst[k]:.3g}°", fontsize=8)
        ax.tick_params(labelsize=6)
    more = f"; {M - len(shown)} motions with smaller errors not shown" if len(shown) < M else ""
    fig.suptitle(f"Residuals in image i ({unit}): arrow = turn toward the epipolar plane, "
                 f"length {scale:.3g} {unit} per degree{more}", fontsize=9)
    fig.tight_layout()
    return fig


# -- frames in 3D --------------------------------------------------------------------------------
def _triad(ax, T: np.ndarray, length: float, lw: float = 1.2, label: Optional[str] = None,
           alpha: float = 1.0) -> None:
    o = T[:3, 3]
    for i, col in enumerate(("#d62728", "#2ca02c", "#1f77b4")):
        a = o + length * T[:3, i]
        ax.plot([o[0], a[0]], [o[1], a[1]], [o[2], a[2]], color=col, lw=lw, alpha=alpha)
    if label:
        ax.text(o[0], o[1], o[2], label, fontsize=7)


def frames_3d(T_base_gripper: Optional[np.ndarray], X: Optional[np.ndarray], setup: str,
              units: Optional[str] = None, size: tuple[float, float] = (6.5, 5.5),
              max_views: int = 60):
    """The base frame, every view's gripper frame (thin) and camera frame (thick, through X)
    in the robot's base frame; axes x red, y green, z blue.  Eye-to-hand: one camera, X itself.
    Without poses, the gripper at the origin and the camera at X."""
    fig = _fig(*size)
    ax = fig.add_subplot(111, projection="3d")
    if T_base_gripper is None:
        P = np.eye(4)[None]
    else:
        P = np.asarray(T_base_gripper, float)
        if P.shape[0] > max_views:
            P = P[np.linspace(0, P.shape[0] - 1, max_views).round().astype(int)]
    if setup == "eye-to-hand":
        cams = [] if X is None else [np.asarray(X, float)]
    else:
        cams = [] if X is None else [T @ np.asarray(X, float) for T in P]
    pts = np.vstack([P[:, :3, 3]] + [c[None, :3, 3] for c in cams] + [np.zeros((1, 3))])
    extent = float(np.max(np.ptp(pts, axis=0))) or 1.0
    L = 0.12 * extent
    _triad(ax, np.eye(4), 1.5 * L, lw=2.0, label="base")
    if P.shape[0] > 1:
        ax.plot(P[:, 0, 3], P[:, 1, 3], P[:, 2, 3], color="0.6", lw=0.8)
    for v, T in enumerate(P):
        _triad(ax, T, 0.6 * L, lw=0.8, alpha=0.7)
    for v, C in enumerate(cams):
        _triad(ax, C, L, lw=1.8, label="camera" if v == 0 else None)
        if setup != "eye-to-hand":
            a, b = P[v, :3, 3], C[:3, 3]
            ax.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], color="k", lw=0.5, alpha=0.5)
    lo, hi = pts.min(axis=0) - L, pts.max(axis=0) + L
    c, r = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    u = f" [{units}]" if units else ""
    ax.set_xlabel("x" + u, fontsize=7)
    ax.set_ylabel("y" + u, fontsize=7)
    ax.set_zlabel("z" + u, fontsize=7)
    ax.tick_params(labelsize=6)
    what = "gripper (thin) and camera (thick) frames" if setup != "eye-to-hand" else \
        "gripper frames (thin), the fixed camera (thick)"
    ax.set_title(f"Base, {what}\nx red, y green, z blue", fontsize=9)
    return fig


# -- uncertainty ---------------------------------------------------------------------------------
def uncertainty_bars(unc: dict, units: Optional[str] = None,
                     size: tuple[float, float] = (7.0, 2.8)):
    """1-sigma of X's rotation about the camera axes (deg) and of its translation per axis."""
    fig = _fig(*size)
    r = _finite(unc.get("rotation_deg", [np.nan] * 3))
    t = _finite(unc.get("translation", [np.nan] * 3))
    cols = ["#d62728", "#2ca02c", "#1f77b4"]
    for i, (vals, lab) in enumerate(((r, "rotation 1-sigma [deg]\nabout camera x / y / z"),
                                     (t, f"translation 1-sigma [{units or 'robot units'}]\n"
                                         "along x / y / z"))):
        ax = fig.add_subplot(1, 2, i + 1)
        ax.bar(["x", "y", "z"], vals, color=cols)
        for k, v in enumerate(vals):
            if math.isfinite(v):
                ax.text(k, v, f"{v:.3g}", ha="center", va="bottom", fontsize=7)
        ax.set_title(lab, fontsize=8)
        if np.isfinite(vals).any():
            ax.set_ylim(0, 1.15 * float(np.nanmax(vals)) or 1.0)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


# -- the calibration board -----------------------------------------------------------------------
def per_view_reprojection(per_view_rms: Sequence[Sequence[Any]], pose_outliers: Sequence[dict] = (),
                          outlier_rms: Optional[dict] = None, rms: Optional[float] = None,
                          units: str = "px", robot_units: Optional[str] = None,
                          size: Optional[tuple[float, float]] = None):
    """Each view's reprojection RMS at the board answer (result.json ``board.per_view_rms``:
    [view, RMS]) as a bar, the overall RMS dashed.  The views left out as robot-pose outliers
    (``board.robot_pose_outliers``) in red, labelled with their rotation / translation error:
    a bar at their RMS through the board's X and Z at the recorded robot pose where
    ``outlier_rms`` ({view: RMS}) knows it, else a mark on the axis.  An outlier far above the
    kept views is cut at the axis' top (its value in the label), so the kept views stay
    readable."""
    kept = {int(v): float(r) for v, r in per_view_rms}
    out = {int(o["view"]): o for o in pose_outliers}
    known = {int(v): float(r) for v, r in (outlier_rms or {}).items() if r is not None}
    views = sorted(set(kept) | set(out))
    n = len(views)
    fig = _fig(*(size or (max(5.0, min(14.0, 0.32 * n + 2.0)), 3.2)))
    ax = fig.add_subplot(111)
    x = {v: k for k, v in enumerate(views)}
    top = 1.6 * max(list(kept.values()) + [float(rms or 0.0)], default=0.0) or 1.0
    ax.bar([x[v] for v in kept], list(kept.values()), 0.7, color=C_U,
           label=f"views in the solve ({len(kept)})")
    u = robot_units or "robot units"
    for v, o in sorted(out.items()):
        r = known.get(v)
        lab = f"{float(o['rotation_deg']):.3g}°\n{float(o['translation']):.3g} {u}"
        if r is None:
            ax.plot([x[v]], [0.0], "x", color=C_OUT, ms=9, mew=2, clip_on=False)
            y = 0.04 * top
        else:
            ax.bar([x[v]], [min(r, top)], 0.7, color=C_OUT, hatch="//" if r > top else None)
            lab = f"{r:.3g} {units}\n" + lab if r > top else lab
            y = min(r, top)
        ax.text(x[v], y, lab, ha="center", va="bottom", fontsize=7, color=C_OUT)
    handles = []
    if out:
        from matplotlib.patches import Patch

        handles.append(Patch(color=C_OUT, label=f"left out: robot-pose outlier ({len(out)};\n"
                                                "its rotation / translation error)"))
    if rms is not None:
        ax.axhline(float(rms), color="k", ls="--", lw=0.9, label=f"overall RMS {float(rms):.3g} "
                                                                f"{units}")
    ax.set_ylim(0, 1.25 * top if out else top)
    ax.set_xticks(range(n))
    ax.set_xticklabels([str(v) for v in views], fontsize=7 if n <= 30 else 6,
                       rotation=0 if n <= 30 else 90)
    ax.set_xlabel("view")
    ax.set_ylabel(f"reprojection RMS [{units}]")
    ax.grid(alpha=0.3, axis="y")
    h, _ = ax.get_legend_handles_labels()
    ax.legend(handles=h + handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("Board reprojection per view")
    return fig

"""HTML pieces of the report and of the notebook views: tables from result.json pieces, figures
as inline ``<img>`` data, one self-contained page (no script, no network, no other file)."""
from __future__ import annotations

import html
import math
from typing import Any, Iterable, Optional, Sequence

__all__ = ["esc", "fmt", "table", "figure", "summary_rows", "uncertainty_rows", "compare_table",
           "page", "STYLE", "x_difference", "board_x_rows", "board_rows", "intrinsics_rows",
           "pose_outlier_rows"]

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 1.5em auto;
       max-width: 1100px; color: #222; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
h3 { font-size: 1em; margin: 1em 0 0.3em; }
table.bbhec { border-collapse: collapse; font-size: 0.9em; margin: 0.4em 0; }
table.bbhec th, table.bbhec td { border: 1px solid #ddd; padding: 2px 8px; text-align: left; }
table.bbhec th { background: #f4f4f4; } table.bbhec td.num { text-align: right;
  font-variant-numeric: tabular-nums; }
.note { color: #666; font-size: 0.85em; } .warn { color: #a33; }
.status-optimal { color: #1a7f37; font-weight: bold; } .status-other { color: #b35900; font-weight: bold; }
figure { margin: 0.6em 0; } figure img { max-width: 100%; height: auto; }
pre.X { background: #f8f8f8; padding: 0.4em; font-size: 0.85em; display: inline-block; }
"""


def esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def fmt(value: Any, digits: int = 4) -> str:
    """A number to ``digits`` significant digits ('–' for None/NaN), anything else as text."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, (int, float)) or hasattr(value, "__float__"):
        try:
            f = float(value)
        except (TypeError, ValueError):
            return esc(value)
        if not math.isfinite(f):
            return "–"
        if isinstance(value, int):
            return str(value)
        return f"{f:.{digits}g}"
    return esc(value)


def table(rows: Iterable[Sequence[Any]], head: Optional[Sequence[str]] = None,
          raw: bool = False) -> str:
    """An HTML table; cells are escaped (numbers formatted) unless ``raw``; with no ``head`` the
    first cell of each row is a header cell (a key-value table)."""
    out = ['<table class="bbhec">']
    if head:
        out.append("<tr>" + "".join(f"<th>{esc(h)}</th>" for h in head) + "</tr>")
    for row in rows:
        cells = []
        for i, v in enumerate(row):
            num = isinstance(v, (int, float)) and not isinstance(v, bool)
            text = str(v) if raw and isinstance(v, str) else fmt(v)
            if head is None and i == 0:
                cells.append(f"<th>{text}</th>")
            else:
                cells.append(f'<td class="num">{text}</td>' if num else f"<td>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def figure(uri: str, caption: str, alt: str) -> str:
    return (f'<figure><img class="bbhec-figure" src="{uri}" alt="{esc(alt)}">'
            f"<figcaption class=\"note\">{esc(caption)}</figcaption></figure>")


def _status(status: str) -> str:
    cls = "status-optimal" if status == "optimal" else "status-other"
    return f'<span class="{cls}">{esc(status)}</span>'


def summary_rows(result: dict) -> list[list[Any]]:
    """Key-value rows of a result.json: status, errors, bound, gap, X's forms, time, input."""
    unit = result.get("units") or "robot units"
    frame = "T_base_cam" if result.get("setup") == "eye-to-hand" else "T_gripper_cam"
    X = result.get("X") or []
    xs = "\n".join("  ".join(f"{float(v): .6f}" for v in row) for row in X)
    q = result.get("rotation_quat_wxyz") or []
    tr = result.get("translation") or []
    rv = result.get("rotation_axis_angle") or [0.0, 0.0, 0.0]
    angle = math.degrees(math.sqrt(sum(float(v) ** 2 for v in rv)))
    stats = result.get("stats") or {}
    inp = result.get("input") or {}
    rows: list[list[Any]] = [
        ["status", _status(str(result.get("status")))],
        ["max angular error (reported X)", f"{fmt(result.get('error_deg'), 6)}°"],
        ["certified lower bound", f"{fmt(result.get('lower_bound_deg'), 6)}° (no X with "
                                  f"|t|<sub>∞</sub> ≤ {fmt((result.get('options') or {}).get('max_translation'))} "
                                  f"{esc(unit)} does better)"],
        ["gap", f"{fmt(result.get('gap_deg'), 4)}°"],
    ]
    linf = result.get("linf")
    if isinstance(linf, dict):
        rows.append(["certified L∞ optimum", f"{fmt(linf.get('error_deg'), 6)}° "
                                             f"(status {esc(linf.get('status'))})"])
    rows += [
        [f"X = {frame}", f'<pre class="X">{esc(xs)}</pre>'],
        ["quaternion (w, x, y, z)", esc(", ".join(f"{float(v):.6f}" for v in q))],
        ["rotation angle", f"{angle:.4f}°"],
        ["translation", esc(", ".join(f"{float(v):.6g}" for v in tr)) + f" {esc(unit)}"],
        ["setup", esc(result.get("setup"))],
    ]
    thr = result.get("inlier_threshold_deg")
    if thr is not None:
        rows.append(["inlier threshold", f"{fmt(thr)}°, {len(result.get('outliers') or [])} "
                                         "correspondences removed as outliers"])
    extra = [f"{fmt(stats.get('wall_time_s'), 3)} s" if "wall_time_s" in stats else None,
             f"{int(stats['cubes_visited'])} cubes" if "cubes_visited" in stats else None,
             f"{int(stats['threads'])} threads" if "threads" in stats else None]
    rows.append(["search", esc(", ".join(e for e in extra if e)) or "–"])
    rows.append(["input", esc(f"{inp.get('path') or '<memory>'}: {inp.get('N')} correspondences "
                              f"in {inp.get('M')} motions")
                 + (f'<br><span class="note">sha256 {esc(inp.get("sha256"))}</span>'
                    if inp.get("sha256") else "")])
    rows.append(["bbhec", esc(result.get("bbhec_version") or "?")])
    return rows


def uncertainty_rows(unc: dict, units: Optional[str]) -> list[list[Any]]:
    u = units or "robot units"
    r, t = unc.get("rotation_deg") or [], unc.get("translation") or []
    rows: list[list[Any]] = [
        ["rotation 1-sigma (camera x, y, z)", ", ".join(f"{fmt(v, 3)}°" for v in r)],
        [f"translation 1-sigma (x, y, z)", ", ".join(fmt(v, 3) for v in t) + f" {esc(u)}"],
    ]
    weak = unc.get("weakest")
    if weak == "rotation":
        w = unc.get("weakest_rotation") or {}
        rows.append(["weakest direction", f"rotation about camera axis "
                     f"({', '.join(f'{float(a):+.2f}' for a in w.get('axis_camera', []))}), "
                     f"1-sigma {fmt(w.get('sigma_deg'), 3)}°"])
    elif weak == "translation":
        w = unc.get("weakest_translation") or {}
        rows.append(["weakest direction", f"translation along "
                     f"({', '.join(f'{float(a):+.2f}' for a in w.get('axis', []))}), "
                     f"1-sigma {fmt(w.get('sigma'), 3)} {esc(u)}"])
    nm = unc.get("next_motion")
    if isinstance(nm, dict):
        ax = nm.get("axis_camera") or []
        rows.append(["next motion that shrinks it most",
                     f"rotate the camera {fmt(nm.get('angle_deg'), 3)}° about its axis "
                     f"({', '.join(f'{float(a):+.2f}' for a in ax)}) around the scene "
                     f"{fmt(nm.get('scene_depth'), 3)} {esc(u)} ahead: 1-sigma "
                     f"{fmt(nm.get('sigma_before'), 3)} → {fmt(nm.get('sigma_after'), 3)}"])
    if unc.get("residual_sigma_deg") is not None:
        rows.append(["residual sigma", f"{fmt(unc.get('residual_sigma_deg'), 3)}°"])
    if unc.get("method"):
        rows.append(["method", esc(unc["method"])])
    return rows


# -- the calibration board -----------------------------------------------------------------------
def x_difference(A: Any, B: Any) -> tuple[float, float]:
    """(angle of the rotation between A and B in degrees, distance of their translations) of
    two 4x4 transforms (:func:`bbhec.geometry.transform_difference`)."""
    from ..geometry import transform_difference

    return transform_difference(A, B)


def _K_text(K: Any) -> str:
    return (f"fx {float(K[0][0]):.2f}, fy {float(K[1][1]):.2f}, cx {float(K[0][2]):.2f}, "
            f"cy {float(K[1][2]):.2f}")


def board_x_rows(result: dict) -> list[list[Any]]:
    """Rows (name, quaternion, translation, max 2D-2D error, rotation and translation from the
    board X) of the board X, the 2D-2D refined X (where result.json's ``refined`` has one) and
    the certified L∞ X (``linf``)."""
    import numpy as np

    from ..geometry import quat_wxyz_from_R

    board = result["board"]
    cands = [("board (reported X)", board.get("X"), result.get("error_deg")),
             ("2D-2D refined", (result.get("refined") or {}).get("X"), None),
             ("certified L∞ (2D-2D)", (result.get("linf") or {}).get("X"),
              (result.get("linf") or {}).get("error_deg"))]
    rows = []
    for name, X, err in cands:
        if X is None:
            continue
        T = np.asarray(X, dtype=float)
        rot, dist = x_difference(board["X"], T)
        rows.append([name, esc(", ".join(f"{v:.6f}" for v in quat_wxyz_from_R(T[:3, :3]))),
                     esc(", ".join(f"{v:.6g}" for v in T[:3, 3])), fmt(err, 5),
                     fmt(rot, 3), fmt(dist, 3)])
    return rows


def board_rows(board: dict, units: Optional[str]) -> list[list[Any]]:
    """Key-value rows of the board block: views and points, reprojection RMS / max, the
    estimated noise, the relaxation certificate, the bundle adjustment."""
    u = units or "robot units"
    px = "px" if board.get("units") == "px" else "(normalised)"
    noise = board.get("noise") or {}
    rel = board.get("relaxation") or {}
    failed = (board.get("pnp") or {}).get("failed") or []
    views = f"{len(board.get('views') or [])} views in the solve, {board.get('points')} points"
    if failed:
        views += "; no PnP pose in " + ", ".join(f"view {v} ({why})" for v, why in failed)
    sigma = f"pixels {fmt(noise.get('pixel'), 3)} {px}"
    if noise.get("robot_rotation_deg") is None:
        sigma += "; robot poses taken as exact"
    else:
        sigma += f"; robot rotation {fmt(noise.get('robot_rotation_deg'), 3)}°"
        axes = noise.get("robot_rotation_axes_deg")
        if noise.get("robot_rotation_model") == "anisotropic" and axes:
            sigma += " (about gripper x/y/z " + ", ".join(f"{fmt(a, 3)}°" for a in axes) + ")"
        sigma += f", robot translation {fmt(noise.get('robot_translation'), 3)} {u}"
    gap, ratio = rel.get("relative_gap"), rel.get("eigenvalue_ratio")
    tight = gap is not None and ratio is not None and gap < 1e-6 and ratio < 1e-4
    cert = (f"relative gap {_sci(gap)}, eigenvalue ratio {_sci(ratio)} ("
            + ("tight: the start is the global optimum of the algebraic cost" if tight
               else "not tight") + ")")
    return [
        ["views / points", esc(views)],
        ["reprojection RMS / max", f"{fmt(board.get('reprojection_rms_px'), 3)} / "
                                   f"{fmt(board.get('reprojection_max_px'), 3)} {px}"],
        ["estimated noise (1-sigma)", esc(sigma) + f' <span class="note">'
                                                   f"({esc(noise.get('method') or '')})</span>"],
        ["relaxation certificate", esc(cert)],
        ["bundle adjustment", esc(f"{board.get('loss')} loss (scale {fmt(board.get('f_scale'))}), "
                                  f"{board.get('nfev')} evaluations, {board.get('vce_rounds')} "
                                  "variance-component rounds")],
    ] + _scale_rows(board.get("scale"), u)


def _scale_rows(sc: Optional[dict], u: str) -> list[list[Any]]:
    """The board's scale against the robot's translations (``board.scale``): the estimate,
    what was done with it, and how far it moves X's translation."""
    if not isinstance(sc, dict) or sc.get("estimate") is None:
        return []
    how = str(sc.get("action") or "")
    if sc.get("p_off") is not None:
        how += f": off its given size with probability {fmt(sc['p_off'], 2)}"
    if sc.get("used") is not None and float(sc["used"]) != 1.0:
        how += f"; board points scaled by {float(sc['used']):.5g}"
    per = sc.get("X_per_percent")
    move = ("" if per is None else f"; X's translation moves "
            f"{fmt(math.sqrt(sum(float(v) ** 2 for v in per[3:])), 3)} {u} per 1 %")
    return [["board scale (from the robot's translations)",
             esc(f"{float(sc['estimate']):.5f} ± {fmt(sc.get('sigma'), 2)} of the given size "
                 f"({how}){move}")]]


def _sci(value: Any) -> str:
    return "–" if value is None else f"{float(value):.1e}"


def _pm(value: Any, se: Any, scale: float = 1.0, digits: int = 3) -> str:
    """``value ± se`` (each times ``scale``), '–' for a missing value."""
    if value is None:
        return "–"
    return f"{float(value) * scale:+.{digits}g} ± {fmt(None if se is None else float(se) * scale, 2)}"


def intrinsics_rows(board: dict, K_given: Any = None) -> list[list[Any]]:
    """Key-value rows of the intrinsics decision (``intrinsics``, ``intrinsics_test``): the
    likelihood ratio against its threshold, the held-out views' cost and pixel-error changes of
    a free K, whether K was freed, and the refined K (beside the given one) when it was."""
    test = board.get("intrinsics_test")
    freed = board.get("intrinsics") == "free"
    if not isinstance(test, dict):
        how = "refined (free by option)" if freed else ("fixed by option" if board.get("K")
                                                         else "none (normalised input)")
        rows: list[list[Any]] = [["intrinsics", esc(how)]]
    else:
        if test.get("freed"):
            how = "refined: the data reject the given K and a free K predicts held-out views better"
        elif float(test.get("likelihood_ratio") or 0.0) <= float(test.get("threshold") or 0.0):
            how = "kept as given: the data do not reject them"
        elif test.get("cv_worse"):
            how = "kept as given: a free K predicts held-out views worse by one measure"
        else:
            how = "kept as given: a free K does not predict held-out views better"
        rows = [["intrinsics", esc(how)],
                ["likelihood ratio", f"{fmt(test.get('likelihood_ratio'), 4)} (threshold "
                                     f"{fmt(test.get('threshold'), 4)})"]]
        if "cv_cost_difference" in test:
            n = test.get("cv_views")
            rows += [[f"held-out views{'' if n is None else f' ({n})'}: predictive cost, "
                      "free K − given K", _pm(test.get("cv_cost_difference"),
                                             test.get("cv_cost_standard_error"))],
                     ["held-out views: pixel error, free K relative to given K",
                      _pm(test.get("cv_relative_difference"), test.get("cv_standard_error"),
                          100.0) + " %"]]
        elif test.get("cv_note"):
            rows.append(["held-out views", esc(test["cv_note"])])
        rows.append(["freed", "yes" if test.get("freed") else "no"])
    if freed and board.get("K") is not None:
        rows.append(["refined K", esc(_K_text(board["K"]))
                     + ("" if K_given is None else
                        f'<br><span class="note">given: {esc(_K_text(K_given))}</span>')])
    return rows


def pose_outlier_rows(board: dict) -> list[list[Any]]:
    """Per view left out as a robot-pose outlier: view, rotation and translation error, χ²
    statistic, image shift."""
    return [[int(o.get("view")), o.get("rotation_deg"), o.get("translation"),
             o.get("statistic"), o.get("image_shift_px")]
            for o in board.get("robot_pose_outliers") or []]


#: Columns of the compare table: (key, heading, digits).
COMPARE_COLUMNS = (("max_deg", "max °", 4), ("median_deg", "median °", 4), ("rms_deg", "RMS °", 4),
                   ("reprojection_rms_px", "reproj RMS", 3), ("Z_source", "Z from", 0),
                   ("rotation_error_deg", "rot err °", 4), ("translation_error", "trans err", 4),
                   ("lower_bound_deg", "lower bound °", 4), ("status", "status", 0),
                   ("time_s", "time s", 3))


def compare_table(cmp: dict) -> str:
    """The ``bbhec compare --json`` report as a table (best max / RMS in bold), with the skipped
    methods and notes."""
    methods = [m for m in cmp.get("methods", []) if isinstance(m, dict)]
    cols = [c for c in COMPARE_COLUMNS if any(m.get(c[0]) is not None for m in methods)]
    best = {}
    for key in ("max_deg", "median_deg", "rms_deg", "reprojection_rms_px"):
        vals = [float(m[key]) for m in methods if isinstance(m.get(key), (int, float))]
        if vals:
            best[key] = min(vals)
    rows = []
    for m in methods:
        row = [esc(m.get("name"))]
        for key, _, digits in cols:
            v = m.get(key)
            text = fmt(v, digits) if digits else esc("–" if v is None else v)
            if key in best and isinstance(v, (int, float)) and float(v) == best[key]:
                text = f"<b>{text}</b>"
            row.append(text)
        rows.append(row)
    out = [table(rows, head=["method"] + [c[1] for c in cols], raw=True)]
    units = cmp.get("units")
    out.append(f'<p class="note">Errors on the 2D-2D correspondences; reprojection in '
               f"{esc(cmp.get('reprojection_units') or 'normalised units')}; translation error in "
               f"{esc(units or 'robot units')}. Best of each error column in bold.</p>")
    skipped = cmp.get("skipped") or []
    if skipped:
        out.append("<p class=\"note\">Skipped: " + "; ".join(
            f"{esc(s.get('name'))} ({esc(s.get('reason'))})" for s in skipped
            if isinstance(s, dict)) + "</p>")
    for n in cmp.get("notes") or []:
        out.append(f'<p class="note">{esc(n)}</p>')
    return "\n".join(out)


def page(title: str, body: str) -> str:
    """One self-contained HTML5 page (inline style, no script, no external resource)."""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{esc(title)}</title><style>{STYLE}</style></head>\n<body>\n{body}\n"
            "</body></html>\n")

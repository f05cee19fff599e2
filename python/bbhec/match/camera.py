"""Camera intrinsics files for ``bbhec match``: OpenCV YAML/JSON and ROS ``camera_info`` YAML.

Accepted layouts (keys are looked up in this order; the first one present is used):

* intrinsics ``camera_matrix`` | ``K`` | ``k`` | ``cameraMatrix``: 3x3 as an OpenCV matrix node
  (``rows``, ``cols``, ``data``), a nested 3x3 list or 9 numbers row-major;
* distortion ``distortion_coefficients`` | ``dist_coeffs`` | ``D`` | ``d`` | ``distCoeffs``:
  OpenCV order ``k1 k2 p1 p2 [k3 [k4 k5 k6]]`` (an empty list means no distortion);
  ``distortion_model`` (ROS) may be ``plumb_bob`` or ``rational_polynomial`` (that order) or
  ``equidistant``/``fisheye`` (``k1 k2 k3 k4`` of ``cv2.fisheye``); absent means OpenCV's model;
* optional image size ``image_width``/``image_height`` | ``width``/``height`` |
  ``image_size: [w, h]``; when given, every image must have that size.

Files written by OpenCV ``FileStorage`` (``%YAML:1.0`` header, ``!!opencv-matrix`` tags, or its
JSON form), the ROS ``camera_calibration`` YAML and ``rostopic echo`` / ROS 2 ``CameraInfo``
dumps all fit.  YAML is read with PyYAML when it is installed, else with the small parser
:func:`parse_yaml_subset` below (enough for these files), so YAML adds no hard dependency.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from ._common import InputError

__all__ = ["Camera", "load_camera", "parse_yaml_subset", "read_yaml"]

_K_KEYS = ("camera_matrix", "K", "k", "cameraMatrix")
_D_KEYS = ("distortion_coefficients", "dist_coeffs", "D", "d", "distCoeffs")
_PINHOLE_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (4, 5, 8)}
_FISHEYE_MODELS = ("equidistant", "fisheye")


@dataclass
class Camera:
    """Intrinsics of the (single) camera of a match run."""

    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (k,) OpenCV order, or (4,) fisheye k1..k4
    model: str  # "pinhole" (OpenCV's standard model) or "fisheye"
    width: Optional[int] = None
    height: Optional[int] = None
    path: str = ""

    @property
    def focal(self) -> float:
        """Mean focal length in pixels (converts pixel thresholds to normalised units)."""
        return 0.5 * (float(self.K[0, 0]) + float(self.K[1, 1]))

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> undistorted normalised image coordinates (N, 2) (x/z, y/z)."""
        from ._common import require_cv2

        cv2 = require_cv2()
        uv = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2))
        if len(uv) == 0:
            return np.zeros((0, 2))
        if self.model == "fisheye":
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
            out = cv2.fisheye.undistortPoints(uv, self.K, self.dist.reshape(4, 1), criteria=crit)
        elif not np.any(self.dist):
            h = np.concatenate([uv.reshape(-1, 2), np.ones((len(uv), 1))], axis=1)
            n = h @ np.linalg.inv(self.K).T
            return n[:, :2] / n[:, 2:3]
        else:
            # The default cv2.undistortPoints stops after 5 fixed-point rounds (not converged for
            # strong distortion); iterate to convergence instead.
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
            if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
                out = cv2.undistortPointsIter(uv, self.K, self.dist, None, None, crit)
            else:  # OpenCV >= 5: undistortPoints takes the criteria
                out = cv2.undistortPoints(uv, self.K, self.dist, None, None, None, crit)
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (N, 2) -> pixels (N, 2) (applies the distortion)."""
        from ._common import require_cv2

        cv2 = require_cv2()
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        pts = np.concatenate([xy, np.ones((len(xy), 1))], axis=1).reshape(-1, 1, 3)
        z = np.zeros(3)
        if self.model == "fisheye":
            out = cv2.fisheye.projectPoints(pts, z, z, self.K, self.dist.reshape(4, 1))[0]
        else:
            out = cv2.projectPoints(pts, z, z, self.K, self.dist)[0]
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)


# --------------------------------------------------------------------------------------------
# YAML reading


def _strip_opencv_yaml(text: str) -> str:
    """Make OpenCV FileStorage YAML palatable to a YAML 1.1 reader.

    OpenCV writes a non-standard ``%YAML:1.0`` directive and application tags such as
    ``!!opencv-matrix``; both carry no information we need (the node keeps rows/cols/data).
    """
    lines = [ln for ln in text.splitlines() if not ln.lstrip().startswith("%")]
    out = "\n".join(lines)
    return re.sub(r"(?<=[\s:\-\[,])!!?[A-Za-z0-9_.\-:/]+", "", out)


def read_yaml(text: str) -> Any:
    """Parse YAML text (first document), with PyYAML if available, else :func:`parse_yaml_subset`."""
    text = _strip_opencv_yaml(text)
    try:
        import yaml  # type: ignore
    except ImportError:
        return parse_yaml_subset(text)
    docs = yaml.safe_load_all(text)
    for doc in docs:
        return doc
    return None


def _scalar(tok: str) -> Any:
    tok = tok.strip()
    if not tok:
        return None
    if (tok[0] == tok[-1]) and tok[0] in "'\"" and len(tok) >= 2:
        return tok[1:-1]
    low = tok.lower()
    if low in ("null", "~"):
        return None
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in (".nan", "nan"):
        return float("nan")
    if low in (".inf", "+.inf", "inf"):
        return float("inf")
    if low in ("-.inf", "-inf"):
        return float("-inf")
    try:
        return int(tok)
    except ValueError:
        pass
    try:
        return float(tok)
    except ValueError:
        return tok


def _split_top(s: str) -> list:
    """Split a flow collection body at commas of nesting depth 0 (respecting quotes)."""
    parts, depth, cur, quote = [], 0, [], None
    for ch in s:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    if "".join(cur).strip():
        parts.append("".join(cur))
    return parts


def _flow(tok: str) -> Any:
    tok = tok.strip()
    if tok.startswith("[") and tok.endswith("]"):
        return [_flow(p) for p in _split_top(tok[1:-1])]
    if tok.startswith("{") and tok.endswith("}"):
        out = {}
        for p in _split_top(tok[1:-1]):
            k, _, v = p.partition(":")
            out[str(_scalar(k))] = _flow(v)
        return out
    return _scalar(tok)


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def parse_yaml_subset(text: str) -> Any:
    """A small YAML reader for camera files (used when PyYAML is not installed).

    Supports block mappings nested by indentation, block sequences (``- item``, also at the
    indentation of their key), flow sequences/mappings (which may span lines), plain and quoted
    scalars, comments, directives and tags (ignored) and ``---``/``...`` document markers (the
    first document is returned).  Anchors, aliases and multi-line strings are not supported.
    Raises ``ValueError`` on text it cannot read.
    """
    text = _strip_opencv_yaml(text)
    logical: list = []  # (indent, content)
    pending = None
    started = False
    for raw in text.splitlines():
        line = _strip_comment(raw).rstrip()
        if pending is not None:
            pending = (pending[0], pending[1] + " " + line.strip())
            body = pending[1]
            if body.count("[") + body.count("{") <= body.count("]") + body.count("}"):
                logical.append(pending)
                pending = None
            continue
        if not line.strip():
            continue
        if line.strip() == "---":
            if started:
                break
            started = True
            continue
        if line.strip() == "...":
            break
        started = True
        indent = len(line) - len(line.lstrip(" "))
        if "\t" in line[:indent + 1]:
            raise ValueError("tabs are not allowed for YAML indentation")
        body = line.strip()
        if body.count("[") + body.count("{") > body.count("]") + body.count("}"):
            pending = (indent, body)
            continue
        logical.append((indent, body))
    if pending is not None:
        raise ValueError("unterminated flow collection ([...] or {...})")
    if not logical:
        return None

    pos = 0

    def parse_block(indent: int) -> Any:
        nonlocal pos
        if logical[pos][1].startswith("- ") or logical[pos][1] == "-":
            return parse_seq(indent)
        return parse_map(indent)

    def parse_seq(indent: int) -> list:
        nonlocal pos
        out = []
        while pos < len(logical):
            ind, body = logical[pos]
            if ind != indent or not (body.startswith("- ") or body == "-"):
                break
            item = body[1:].strip()
            pos += 1
            if not item:
                if pos < len(logical) and logical[pos][0] > indent:
                    out.append(parse_block(logical[pos][0]))
                else:
                    out.append(None)
            elif _is_key(item):
                # "- key: value" starts a mapping inside the sequence.
                logical.insert(pos, (indent + 2, item))
                out.append(parse_map(indent + 2))
            else:
                out.append(_flow(item))
        return out

    def parse_map(indent: int) -> dict:
        nonlocal pos
        out: dict = {}
        while pos < len(logical):
            ind, body = logical[pos]
            if ind < indent:
                break
            if ind > indent:
                raise ValueError(f"unexpected indentation at {body!r}")
            if body.startswith("- "):
                break
            if not _is_key(body):
                raise ValueError(f"expected 'key: value', got {body!r}")
            key, _, rest = body.partition(":")
            key = str(_scalar(key))
            rest = rest.strip()
            pos += 1
            if rest:
                out[key] = _flow(rest)
            elif pos < len(logical) and (
                logical[pos][0] > indent
                or (logical[pos][0] == indent and logical[pos][1].startswith("- "))
            ):
                out[key] = parse_block(logical[pos][0])
            else:
                out[key] = None
        return out

    def _is_key(body: str) -> bool:
        if body[0] in "[{'\"":
            return bool(re.match(r"^(['\"]).*?\1\s*:(\s|$)", body))
        return bool(re.match(r"^[^:]+:(\s|$)", body))

    result = parse_block(logical[0][0])
    if pos != len(logical):
        raise ValueError(f"could not parse YAML near {logical[pos][1]!r}")
    return result


# --------------------------------------------------------------------------------------------
# Camera files


def _find(d: dict, keys) -> tuple:
    for k in keys:
        if k in d:
            return k, d[k]
    return None, None


def _matrix(value: Any, key: str, path: str, shape: Optional[tuple]) -> np.ndarray:
    """An OpenCV matrix node ``{rows, cols, data}``, nested list or flat list -> array."""
    if isinstance(value, dict):
        if "data" not in value:
            raise InputError(f"{path}: '{key}' has no 'data' entry", key=key)
        data = value["data"]
        rows, cols = value.get("rows"), value.get("cols")
    else:
        data, rows, cols = value, None, None
    if data is None:
        data = []
    try:
        arr = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{path}: '{key}' is not a list of numbers", key=key) from None
    if rows is not None and cols is not None and arr.size != int(rows) * int(cols):
        raise InputError(
            f"{path}: '{key}' says rows={rows}, cols={cols} but has {arr.size} numbers", key=key
        )
    if shape is not None:
        if arr.size != int(np.prod(shape)):
            raise InputError(
                f"{path}: '{key}' must have {int(np.prod(shape))} numbers ({shape[0]}x{shape[1]}), got {arr.size}",
                key=key,
            )
        arr = arr.reshape(shape)
    else:
        arr = arr.reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{path}: '{key}' has non-finite values", key=key)
    return arr


def load_camera(path: str) -> Camera:
    """Read an intrinsics file (see the module docstring); raise :class:`InputError` on faults."""
    if not os.path.isfile(path):
        raise InputError(f"camera file {path!r} does not exist", key="camera")
    try:
        with open(path, "r", encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"camera file {path!r} cannot be read: {e}", key="camera") from None
    ext = os.path.splitext(path)[1].lower()
    data: Any = None
    try:
        if ext == ".json" or text.lstrip().startswith("{"):
            data = json.loads(text)
        else:
            data = read_yaml(text)
    except Exception as e:  # any parse failure -> one line
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"camera file {path!r} is not valid YAML/JSON: {first}", key="camera") from None
    if isinstance(data, dict) and "camera_info" in data and isinstance(data["camera_info"], dict):
        data = data["camera_info"]
    if not isinstance(data, dict):
        raise InputError(f"camera file {path!r} does not hold a mapping of keys", key="camera")

    kkey, kval = _find(data, _K_KEYS)
    if kkey is None:
        raise InputError(
            f"{path}: missing intrinsics key 'camera_matrix' (or ROS 'K'/'k')", key="camera_matrix"
        )
    K = _matrix(kval, kkey, path, (3, 3))
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0):
        raise InputError(
            f"{path}: '{kkey}' is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0",
            key=kkey,
        )
    dkey, dval = _find(data, _D_KEYS)
    if dkey is None:
        raise InputError(
            f"{path}: missing distortion key 'distortion_coefficients' (or ROS 'D'/'d'; use [] for none)",
            key="distortion_coefficients",
        )
    dist = _matrix(dval, dkey, path, None)
    model_raw = data.get("distortion_model")
    model = str(model_raw).strip().lower() if model_raw is not None else ""
    if model in _FISHEYE_MODELS:
        if dist.size != 4:
            raise InputError(f"{path}: '{dkey}' must have 4 numbers for the {model} model, got {dist.size}", key=dkey)
        cam_model = "fisheye"
    elif model in _PINHOLE_MODELS or model == "":
        allowed = _PINHOLE_MODELS.get(model, (4, 5, 8, 12, 14))
        if dist.size == 0:
            dist = np.zeros(5)
        elif dist.size not in allowed:
            raise InputError(
                f"{path}: '{dkey}' has {dist.size} numbers; expected {' or '.join(map(str, allowed))}"
                + (f" for distortion_model {model}" if model else ""),
                key=dkey,
            )
        cam_model = "pinhole"
    else:
        raise InputError(
            f"{path}: unsupported distortion_model {model_raw!r} (use plumb_bob, rational_polynomial or equidistant)",
            key="distortion_model",
        )

    width = height = None
    for wk, hk in (("image_width", "image_height"), ("width", "height")):
        if wk in data or hk in data:
            if wk not in data or hk not in data:
                missing = hk if wk in data else wk
                raise InputError(f"{path}: has '{wk if wk in data else hk}' but misses '{missing}'", key=missing)
            width, height = data[wk], data[hk]
            break
    else:
        if "image_size" in data:
            sz = _matrix(data["image_size"], "image_size", path, None)
            if sz.size != 2:
                raise InputError(f"{path}: 'image_size' must be [width, height]", key="image_size")
            width, height = sz
    if width is not None:
        try:
            width, height = int(width), int(height)
        except (TypeError, ValueError):
            raise InputError(f"{path}: image width/height are not integers", key="image_width") from None
        if width == 0 and height == 0:  # ROS uses 0 for "unknown"
            width = height = None
        elif width <= 0 or height <= 0:
            raise InputError(f"{path}: image size {width}x{height} is not positive", key="image_width")
    return Camera(K=K, dist=dist, model=cam_model, width=width, height=height, path=path)

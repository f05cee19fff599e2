"""Test scenes for ``bbhec match``: textured planes seen through known robot poses and a known X.

The scene is a set of textured rectangles in the scene frame (the robot base for eye-in-hand,
the gripper for eye-to-hand): a floor, a back wall and a box on the floor (natural-feature
mode), optionally with a chessboard or ChArUco board lying on the floor (board mode).  Each
image is rendered by casting one ray per pixel through the camera model (OpenCV pinhole +
distortion, the same model ``bbhec match`` undistorts), so the distortion is exact, occlusion
is a per-pixel depth test, and each rectangle's texture is sampled with ``cv2.remap``.  Images
are rendered at ``supersample`` times the resolution and reduced with ``cv2.INTER_AREA``
(anti-aliasing), then get a little Gaussian noise (1 grey level).

:func:`make_dataset` writes a folder that ``bbhec match`` reads: ``images/view_XX.png``,
``poses.csv`` (``T_base_gripper``, 16 numbers per row), ``camera.yaml`` (written by OpenCV
``FileStorage``) and ``X_true.txt``, and returns the ground truth.  Eight 640x480 views take
about two seconds (textures included).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ._common import require_cv2
from .camera import Camera

__all__ = ["Plane", "Scene", "default_camera", "default_X", "texture", "textured_scene", "add_board",
           "look_at", "orbit_poses", "render", "make_dataset"]


@dataclass
class Plane:
    """A textured rectangle ``origin + s*u + t*v``, ``s in [0, width]``, ``t in [0, height]``.

    ``u``, ``v`` are orthonormal; ``texture`` (uint8, rows along v) covers the rectangle.  The
    texture reads unmirrored from the side that ``u x v`` points away from.
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    width: float
    height: float
    texture: np.ndarray
    name: str = ""

    def point(self, s: float, t: float) -> np.ndarray:
        return self.origin + s * self.u + t * self.v


@dataclass
class Scene:
    planes: list
    background: int = 90
    board_points: Optional[np.ndarray] = None  # (K, 3) board corners in the base frame, index order
    board_spec: str = ""
    extras: dict = field(default_factory=dict)


def default_camera() -> Camera:
    """640x480 camera with noticeable barrel distortion (so undistortion matters)."""
    K = np.array([[525.0, 0.0, 321.5], [0.0, 523.0, 238.2], [0.0, 0.0, 1.0]])
    dist = np.array([-0.15, 0.05, 0.0008, -0.0005, 0.0])
    return Camera(K=K, dist=dist, model="pinhole", width=640, height=480, path="<render>")


def _rot(axis, deg: float) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    th = np.radians(deg)
    Kx = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def default_X() -> np.ndarray:
    """A plausible ``T_gripper_cam``: camera looking along the tool axis, offset and tilted."""
    X = np.eye(4)
    X[:3, :3] = _rot([0, 0, 1], 88.0) @ _rot([1, 0.3, 0], 7.0)
    X[:3, 3] = [0.032, -0.051, 0.084]
    return X


def texture(h: int, w: int, rng: np.random.Generator, shapes: int = 500) -> np.ndarray:
    """A feature-rich grey texture: multi-scale noise, random polygons, discs, lines and letters."""
    cv2 = require_cv2()
    img = np.zeros((h, w), np.float32)
    for cells, amp in ((6, 50.0), (20, 30.0), (70, 18.0)):
        g = rng.normal(size=(cells, max(2, int(cells * w / h)))).astype(np.float32)
        img += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    img = np.clip(128 + img, 0, 255).astype(np.uint8)
    scale = min(h, w)
    for _ in range(shapes):
        col = int(rng.integers(0, 256))
        kind = rng.integers(0, 4)
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        r = int(rng.uniform(0.006, 0.05) * scale) + 2
        if kind == 0:
            cv2.circle(img, c, r, col, -1, lineType=cv2.LINE_AA)
        elif kind == 1:
            n = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            rad = r * rng.uniform(0.5, 1.5, n)
            pts = np.stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)], 1).astype(np.int32)
            cv2.fillPoly(img, [pts], col, lineType=cv2.LINE_AA)
        elif kind == 2:
            d = rng.uniform(-1, 1, 2) * 3 * r
            cv2.line(img, c, (int(c[0] + d[0]), int(c[1] + d[1])), col, int(rng.integers(1, 4)), lineType=cv2.LINE_AA)
        else:
            txt = "".join(chr(int(rng.integers(65, 91))) for _ in range(int(rng.integers(1, 4))))
            cv2.putText(img, txt, c, cv2.FONT_HERSHEY_SIMPLEX, r / 12.0, col, max(1, r // 8), cv2.LINE_AA)
    return img


def textured_scene(seed: int = 0, texel: float = 0.001) -> Scene:
    """Floor (1.2 x 0.9 m, z = 0), back wall (y = 0.45, 0.6 m high) and a 0.2 x 0.15 x 0.12 m box."""
    rng = np.random.default_rng(seed)
    ex, ey, ez = np.eye(3)

    def plane(o, u, v, w, h, name):
        tex = texture(int(round(h / texel)), int(round(w / texel)), rng, shapes=int(350 * w * h) + 40)
        return Plane(np.asarray(o, float), np.asarray(u, float), np.asarray(v, float), w, h, tex, name)

    planes = [
        plane([-0.6, 0.45, 0.0], ex, -ey, 1.2, 0.9, "floor"),
        plane([-0.6, 0.45, 0.6], ex, -ez, 1.2, 0.6, "wall"),
    ]
    bx, by, bz, bw, bd, bh = -0.28, -0.05, 0.0, 0.20, 0.15, 0.12
    planes += [
        plane([bx, by + bd, bz + bh], ex, -ey, bw, bd, "box-top"),
        plane([bx, by, bz + bh], ex, -ez, bw, bh, "box-front"),
        plane([bx, by + bd, bz + bh], -ey, -ez, bd, bh, "box-left"),
        plane([bx + bw, by, bz + bh], ey, -ez, bd, bh, "box-right"),
    ]
    return Scene(planes=planes)


def add_board(scene: Scene, spec: str, origin=(-0.02, -0.31), texel: float = 0.00025) -> Scene:
    """Lay a board (``chessboard:COLSxROWS:SQUARE`` or a ``charuco:...`` spec) on the floor.

    The board plane sits 0.1 mm above the floor at ``origin`` (x, y of its outer corner) and
    its texture is drawn at ``texel`` metres per pixel.  ``scene.board_points`` gets the
    corners in the base frame in the detector's index order (row-major, COLS per row).
    """
    cv2 = require_cv2()
    from .board import make_charuco_board, parse_board_spec

    bs = parse_board_spec(spec)
    margin = bs.square * 0.6
    ex, ey, _ = np.eye(3)
    if bs.kind == "chessboard":
        sq_c, sq_r = bs.cols + 1, bs.rows + 1
        w, h = sq_c * bs.square + 2 * margin, sq_r * bs.square + 2 * margin
        W, H = int(round(w / texel)), int(round(h / texel))
        tex = np.full((H, W), 235, np.uint8)
        px = bs.square / texel
        m = margin / texel
        for r in range(sq_r):
            for c in range(sq_c):
                if (r + c) % 2 == 0:
                    x0, y0 = m + c * px, m + r * px
                    tex[int(round(y0)) : int(round(y0 + px)), int(round(x0)) : int(round(x0 + px))] = 20
        rr, cc = np.mgrid[0 : bs.rows, 0 : bs.cols]
        local = np.stack([margin + (cc.ravel() + 1) * bs.square, margin + (rr.ravel() + 1) * bs.square], 1)
    else:
        board = make_charuco_board(bs)
        w, h = bs.cols * bs.square + 2 * margin, bs.rows * bs.square + 2 * margin
        W, H = int(round(w / texel)), int(round(h / texel))
        inner = board.generateImage((int(round(bs.cols * bs.square / texel)), int(round(bs.rows * bs.square / texel))), marginSize=0, borderBits=1)
        tex = np.full((H, W), 255, np.uint8)
        m = int(round(margin / texel))
        tex[m : m + inner.shape[0], m : m + inner.shape[1]] = inner
        tex = np.clip(tex.astype(np.int32) * 215 // 255 + 20, 0, 255).astype(np.uint8)
        corners = np.asarray(board.getChessboardCorners(), float).reshape(-1, 3)
        # OpenCV's ChArUco board frame has y along the image rows (top-left origin), like ours.
        local = np.stack([margin + corners[:, 0], margin + corners[:, 1]], 1)
    # Texture rows run along -y so that the board is seen from its front (not mirrored) from above.
    o = np.array([origin[0], origin[1] + h, 1e-4])
    scene.planes.insert(0, Plane(o, ex, -ey, w, h, tex, "board"))
    scene.board_points = o[None, :] + local[:, :1] * ex[None, :] - local[:, 1:2] * ey[None, :]
    scene.board_spec = spec
    return scene


def look_at(C, target, roll_deg: float = 0.0) -> np.ndarray:
    """``T_scene_cam`` of a camera at ``C`` looking at ``target`` (x right, y down, z forward)."""
    C = np.asarray(C, float)
    z = np.asarray(target, float) - C
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1) @ _rot([0, 0, 1], roll_deg)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = C
    return T


def orbit_poses(n: int, seed: int = 0, target=(0.0, 0.05, 0.08), radius: float = 0.75,
                az_range=(-32.0, 32.0), el_range=(38.0, 62.0), roll_range=(-25.0, 25.0),
                rolls: Optional[list] = None) -> np.ndarray:
    """``n`` camera poses ``T_scene_cam`` around ``target``: azimuth sweeps, elevation and roll vary.

    Consecutive views differ by roughly 10-25 degrees (varied axes), as a robot calibration
    sequence would.  ``rolls`` overrides the random roll angles (degrees).
    """
    rng = np.random.default_rng(seed)
    az = np.linspace(az_range[0], az_range[1], n) + rng.uniform(-4, 4, n)
    el = rng.uniform(el_range[0], el_range[1], n)
    roll = np.asarray(rolls, float) if rolls is not None else rng.uniform(roll_range[0], roll_range[1], n)
    out = []
    tgt = np.asarray(target, float)
    for k in range(n):
        a, e = np.radians(az[k]), np.radians(el[k])
        C = tgt + radius * np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])
        jitter = tgt + rng.uniform(-0.04, 0.04, 3)
        out.append(look_at(C, jitter, roll[k]))
    return np.stack(out)


_RAY_CACHE: dict = {}


def _pixel_rays(camera: Camera, ss: int) -> np.ndarray:
    """Undistorted normalised coordinates (H*ss, W*ss, 2) of the supersampled pixel centres."""
    key = (camera.K.tobytes(), camera.dist.tobytes(), camera.model, camera.width, camera.height, ss)
    if key not in _RAY_CACHE:
        W, H = camera.width, camera.height
        vv, uu = np.mgrid[0 : H * ss, 0 : W * ss].astype(np.float64)
        # Supersampled pixel centre (uu, vv) sits at (uu + 0.5) / ss - 0.5 in output pixels.
        uv = np.stack([(uu + 0.5) / ss - 0.5, (vv + 0.5) / ss - 0.5], axis=-1).reshape(-1, 2)
        _RAY_CACHE.clear()
        _RAY_CACHE[key] = camera.undistort(uv).reshape(H * ss, W * ss, 2)
    return _RAY_CACHE[key]


def render(scene: Scene, camera: Camera, T_scene_cam: np.ndarray, supersample: int = 2,
           noise: float = 1.0, rng: Optional[np.random.Generator] = None) -> np.ndarray:
    """Render one grayscale uint8 image of ``scene`` from the camera pose ``T_scene_cam``.

    Per plane, a point ``o + s u + t v`` has camera coordinates ``G (s, t, 1)`` with
    ``G = Rᵀ [u  v  o − C]``; the ray of normalised image point ``q = (x, y, 1)`` meets the
    plane at ``(s, t, 1) = λ G⁻¹ q`` with depth ``λ = 1 / (G⁻¹ q)_z`` (in front iff positive).
    """
    cv2 = require_cv2()
    ss = int(supersample)
    xy = _pixel_rays(camera, ss)
    x = np.ascontiguousarray(xy[..., 0], dtype=np.float32)
    y = np.ascontiguousarray(xy[..., 1], dtype=np.float32)
    Hs, Ws = x.shape
    R, C = T_scene_cam[:3, :3], T_scene_cam[:3, 3]
    inv_depth = np.zeros((Hs, Ws), np.float32)  # 1/λ of the nearest surface so far (0 = none)
    out = np.full((Hs, Ws), float(scene.background), np.float32)
    for pl in scene.planes:
        G = R.T @ np.stack([pl.u, pl.v, pl.origin - C], axis=1)
        if abs(np.linalg.det(G)) < 1e-12:
            continue  # the plane passes through the camera centre
        Gi = np.linalg.inv(G).astype(np.float32)
        h = [Gi[r, 0] * x + Gi[r, 1] * y + Gi[r, 2] for r in range(3)]
        w = h[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = h[0] / w
            t = h[1] / w
        hit = (w > inv_depth) & (s >= 0) & (s <= pl.width) & (t >= 0) & (t <= pl.height)
        if not np.any(hit):
            continue
        th, tw = pl.texture.shape
        mx = np.where(hit, s * np.float32(tw / pl.width) - 0.5, -10).astype(np.float32)
        my = np.where(hit, t * np.float32(th / pl.height) - 0.5, -10).astype(np.float32)
        val = cv2.remap(pl.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out[hit] = val[hit]
        inv_depth[hit] = w[hit]
    img = cv2.resize(out, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    if noise > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        img = img + rng.normal(0.0, noise, img.shape).astype(np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def make_dataset(folder: str, kind: str = "texture", n_views: int = 8, seed: int = 0,
                 board: Optional[str] = None, X: Optional[np.ndarray] = None,
                 rolls: Optional[list] = None, camera: Optional[Camera] = None,
                 ext: str = ".png", setup: str = "eye-in-hand", **orbit) -> dict:
    """Render a dataset folder (see the module docstring) and return its ground truth.

    ``kind``: ``"texture"`` (floor, wall, box) or ``"board"`` (the same scene with the board
    ``board`` on the floor).  ``setup``: for ``"eye-in-hand"`` the scene is static in the base
    frame and X is ``T_gripper_cam``; for ``"eye-to-hand"`` the scene is carried by the gripper
    (scene frame = gripper frame), the camera is static and X is ``T_base_cam``, so that
    ``T_base_gripper[v] = X @ inv(T_scene_cam[v])``.  Returns a dict: ``images`` (folder),
    ``poses`` (csv path), ``camera`` (yaml path), ``X`` (4x4), ``T_base_gripper`` (V,4,4),
    ``T_scene_cam`` (V,4,4: camera poses in the scene frame), ``camera_model``
    (:class:`Camera`), ``scene`` and ``names`` (image file names).  Extra keyword arguments
    go to :func:`orbit_poses` (``radius``, ``az_range``, ``el_range``, ``roll_range``).
    """
    cv2 = require_cv2()
    cam = camera or default_camera()
    X = default_X() if X is None else np.asarray(X, float)
    scene = textured_scene(seed)
    target = (0.0, 0.05, 0.08)
    if kind == "board":
        add_board(scene, board or "chessboard:9x7:0.03")
        # Look at the board's centre so that it stays in view.
        bp = scene.board_points
        target = tuple(0.5 * (bp.min(axis=0) + bp.max(axis=0)))
    elif kind != "texture":
        raise ValueError(f"unknown scene kind {kind!r}")
    T_bc = orbit_poses(n_views, seed=seed + 1, rolls=rolls, target=target, **orbit)
    if setup == "eye-in-hand":
        T_bg = T_bc @ np.linalg.inv(X)
    elif setup == "eye-to-hand":
        T_bg = X @ np.linalg.inv(T_bc)
    else:
        raise ValueError(f"unknown setup {setup!r}")
    img_dir = os.path.join(folder, "images")
    os.makedirs(img_dir, exist_ok=True)
    rng = np.random.default_rng(seed + 2)
    names = []
    for v in range(n_views):
        img = render(scene, cam, T_bc[v], rng=rng)
        name = f"view_{v:02d}{ext}"
        cv2.imwrite(os.path.join(img_dir, name), img)
        names.append(name)
    poses = os.path.join(folder, "poses.csv")
    with open(poses, "w") as f:
        f.write("# T_base_gripper, row-major 4x4 per image (sorted by file name), metres\n")
        for T in T_bg:
            f.write(",".join(repr(float(x)) for x in T.reshape(-1)) + "\n")
    cam_path = os.path.join(folder, "camera.yaml")
    fs = cv2.FileStorage(cam_path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(cam.width))
    fs.write("image_height", int(cam.height))
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist.reshape(1, -1))
    fs.release()
    what = "T_gripper_cam" if setup == "eye-in-hand" else "T_base_cam"
    np.savetxt(os.path.join(folder, "X_true.txt"), X, header=f"{what} (ground truth, {setup})")
    return {"images": img_dir, "poses": poses, "camera": cam_path, "X": X, "T_base_gripper": T_bg,
            "T_scene_cam": T_bc, "camera_model": cam, "scene": scene, "names": names, "setup": setup}

"""Geometry of the reference: rotations, the exact error of ALGORITHM.md §2, the lens of §3.

Written from the specification alone (it shares no code with the Rust core or with the rest
of the Python package), in plain vectorised numpy.  Every function works on N
correspondences at once; angles are radians.

Notation (ALGORITHM.md §1-§3): ``b = R x_i`` and ``c = R_B R x_j`` are the two rays of a
correspondence in the gripper-i frame, ``tau = (R_B - I) t + t_B`` the baseline from camera
i's centre to camera j's centre.  ``K(a, theta)`` is the circular cone of axis ``a`` and
half-angle ``theta``.

The exact error
---------------
``e(b, c, tau) = inf { eps >= 0 : tau in C(eps) }``, ``C(eps) = K(b, eps) + K(-c, eps)``.

:func:`exact_error` evaluates it in closed form, without bisection.  Proof sketch:

* ``C(eps)`` grows with eps and is closed, so at ``eps = e`` (for ``0 < e < gamma/2``) tau lies
  on the boundary of ``C(e)``.  ``C(e)`` is the convex hull of two circular cones; its boundary
  is made of generators of ``K(b, e)``, generators of ``K(-c, e)`` and the two planar fans on
  the common tangent planes (their normals are the two lens corners of §2/§3).
* Hence ``e`` is one of: ``angle(b, tau)`` (tau on ``dK(b, e)``), ``angle(-c, tau)`` (tau on
  ``dK(-c, e)``), ``eps_f`` (tau on a fan), or ``gamma/2`` (beyond it ``C`` is all of space).
* ``angle(b, tau)`` and ``angle(-c, tau)`` are always achievable (``K(b, eps) ⊂ C(eps)``), and
  so is ``gamma/2`` (a point at infinity on the bisector).  ``eps_f`` is achievable only when
  tau lies inside the fan, which is checked directly (tau is a non-negative combination of the
  two touching generators).  So ``e`` is the least of the achievable candidates.
* The fan value: with ``e1 = (b+c)/|b+c|``, ``e2 = (b-c)/|b-c|``, ``e3 = b×c/|b×c|``, a corner
  is ``n = -u e2 ± sqrt(1-u²) e3`` with ``u = sin(eps)/sin(gamma/2)``; ``n·tau = 0`` gives
  ``u² = (e3·tau)² / ((e2·tau)² + (e3·tau)²)`` (independent of the sign), so
  ``eps_f = asin(u sin(gamma/2))``.  The zero error of noise-free data is the case ``u = 0``.

:func:`exact_error_bisect` is the other evaluation the spec describes (membership by the
support of the polar lens, bisection on eps); the tests hold the two to each other and to a
brute-force search over 3D points.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "rotation_from_rotvec",
    "rotations_from_rotvecs",
    "rotvec_from_rotation",
    "rotation_distance",
    "ray_angle",
    "exact_error",
    "exact_error_bisect",
    "Lens",
    "lens_support",
    "lens_normals",
]

_TINY = 1e-300


# --------------------------------------------------------------------------- rotations
def rotation_from_rotvec(r: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation matrix of the angle-axis vector ``r`` (3,) (angle = |r|)."""
    r = np.asarray(r, dtype=float).reshape(3)
    theta = float(np.linalg.norm(r))
    K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if theta < 1e-8:
        # Series of sin(x)/x and (1-cos x)/x², exact to double precision here.
        a = 1.0 - theta * theta / 6.0
        b = 0.5 - theta * theta / 24.0
    else:
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / (theta * theta)
    return np.eye(3) + a * K + b * (K @ K)


def rotations_from_rotvecs(r: np.ndarray) -> np.ndarray:
    """Rodrigues for a stack of angle-axis vectors (C, 3) -> (C, 3, 3)."""
    r = np.asarray(r, dtype=float).reshape(-1, 3)
    theta = np.sqrt(np.einsum("ci,ci->c", r, r))
    small = theta < 1e-8
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta * theta / 6.0, np.sin(th) / th)
    b = np.where(small, 0.5 - theta * theta / 24.0, (1.0 - np.cos(th)) / (th * th))
    K = np.zeros((r.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2] = -r[:, 2], r[:, 1]
    K[:, 1, 0], K[:, 1, 2] = r[:, 2], -r[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -r[:, 1], r[:, 0]
    return np.eye(3)[None] + a[:, None, None] * K + b[:, None, None] * (K @ K)


def rotvec_from_rotation(R: np.ndarray) -> np.ndarray:
    """The angle-axis vector (angle in [0, pi]) of a rotation matrix."""
    R = np.asarray(R, dtype=float)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = 0.5 * np.linalg.norm(w)
    c = 0.5 * (np.trace(R) - 1.0)
    theta = float(np.arctan2(s, c))
    if theta < 1e-8:
        return 0.5 * w
    if np.pi - theta > 1e-6:
        return theta * w / (2.0 * s)
    # Near pi: the axis from the symmetric part, R + I = 2 a a^T (+ O(pi - theta)).
    S = 0.5 * (R + np.eye(3))
    k = int(np.argmax(np.diag(S)))
    a = S[:, k] / np.sqrt(max(S[k, k], _TINY))
    a /= np.linalg.norm(a)
    if np.dot(a, w) < 0:
        a = -a
    return theta * a


def rotation_distance(R1: np.ndarray, R2: np.ndarray) -> float:
    """Geodesic angle (rad) between two rotations."""
    return float(np.linalg.norm(rotvec_from_rotation(np.asarray(R1).T @ np.asarray(R2))))


# --------------------------------------------------------------------------- helpers
def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # noqa: D401
    """Row-wise cross product of (N, 3) arrays (np.cross is slow on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(a, a))


def _unit(a: np.ndarray) -> np.ndarray:
    n = _norm(a)
    return a / np.maximum(n, _TINY)[..., None]


def ray_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors (rows), accurate for small and for near-pi angles."""
    return np.arctan2(_norm(_cross(a, b)), _dot(a, b))


# --------------------------------------------------------------------------- exact error
def exact_error(b: np.ndarray, c: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The exact error ``e(b, c, tau)`` of ALGORITHM.md §2 for each row, in closed form.

    ``b``, ``c``: (N, 3) rays (need not be unit); ``tau``: (N, 3) baselines.  Returns (N,)
    radians.  ``tau = 0`` gives 0 (the definition's rotation-only motion).
    """
    b = _unit(np.atleast_2d(np.asarray(b, dtype=float)))
    c = _unit(np.atleast_2d(np.asarray(c, dtype=float)))
    tau = np.atleast_2d(np.asarray(tau, dtype=float))
    b, c, tau = np.broadcast_arrays(b, c, tau)
    # e depends on tau's direction only: rescale each row (so that tiny baselines do not
    # underflow to a zero norm) and keep tau = 0 exactly zero.
    m = np.max(np.abs(tau), axis=1)
    tau = tau / np.where(m > 0, m, 1.0)[:, None]
    tn = _norm(tau)
    cr = _cross(b, c)
    sg = _norm(cr)
    gamma = np.arctan2(sg, _dot(b, c))
    half = 0.5 * gamma

    # Candidates that are always achievable.
    e = np.minimum(half, np.minimum(ray_angle(b, tau), ray_angle(-c, tau)))

    # The fan candidate (tau on a common tangent plane of K(b, eps) and K(-c, eps)).
    ok = (sg > 1e-15) & (tn > 0)
    if np.any(ok):
        bb, cc, tt = b[ok], c[ok], tau[ok] / tn[ok, None]
        e2 = _unit(bb - cc)
        e3 = _unit(cr[ok])
        x2 = _dot(e2, tt)
        x3 = _dot(e3, tt)
        S = np.hypot(x2, x3)
        good = S > 1e-15
        u = np.where(good, np.abs(x3) / np.maximum(S, _TINY), 0.0)
        sh = 0.5 * _norm(bb - cc)  # sin(gamma/2)
        eps_f = np.arcsin(np.clip(u * sh, 0.0, 1.0))
        # The corner whose plane contains tau: -u x2 + sigma sqrt(1-u²) x3 = 0.
        sigma = np.where(x2 * x3 >= 0, 1.0, -1.0)
        n = -u[:, None] * e2 + (sigma * np.sqrt(np.maximum(1.0 - u * u, 0.0)))[:, None] * e3
        se = np.sin(eps_f)
        ce = np.cos(eps_f)
        # The generators where the plane n^⊥ touches K(b, eps) and K(-c, eps): n·b = n·(-c) = -sin eps.
        g1 = (bb + se[:, None] * n) / ce[:, None]
        g2 = (-cc + se[:, None] * n) / ce[:, None]
        # tau = lam g1 + mu g2 (tau lies in their plane); both coefficients must be >= 0.
        w = _cross(g1, g2)
        ww = _dot(w, w)
        lam = _dot(_cross(tt, g2), w)
        mu = _dot(_cross(g1, tt), w)
        tol = 1e-12 * ww
        in_fan = good & (ww > 1e-30) & (lam >= -tol) & (mu >= -tol)
        ef = np.where(in_fan, eps_f, np.inf)
        sub = e[ok]
        e[ok] = np.minimum(sub, ef)
    e = np.where(tn > 0, e, 0.0)
    return e


class Lens:
    """The lenses ``Λ_k = K(-p_k, pi/2 - alpha) ∩ K(q_k, pi/2 - alpha)`` of N correspondences.

    The polar cone of ``K(p, alpha) + K(-q, alpha)`` (ALGORITHM.md §2/§3).  Built once per
    rotation and alpha; :meth:`support` then maximises ``n·tau`` over each lens for any tau.
    ``p``, ``q``: (N, 3) unit rays.
    """

    def __init__(self, p: np.ndarray, q: np.ndarray, alpha):
        p = np.asarray(p, dtype=float)
        q = np.asarray(q, dtype=float)
        self.N = p.shape[0]
        alpha = np.broadcast_to(np.asarray(alpha, dtype=float), (self.N,))
        cr = _cross(p, q)
        sg = _norm(cr)
        gamma = np.arctan2(sg, _dot(p, q))
        self.nonempty = (gamma > 2.0 * alpha) & (alpha < 0.5 * np.pi)
        self.idx = np.nonzero(self.nonempty)[0]
        i = self.idx
        self.a1, self.a2 = -p[i], q[i]
        # sin/cos of alpha per lens, as (K, 1) columns for broadcasting against (K, 3).
        self.s = np.sin(alpha[i])[:, None]
        self.c = np.cos(alpha[i])[:, None]
        self.has_corner = sg[i] > 1e-15
        d = p[i] - q[i]
        e2 = _unit(d)
        e3 = _unit(cr[i])
        sh = 0.5 * _norm(d)  # sin(gamma/2)
        u = np.clip(self.s[:, 0] / np.maximum(sh, _TINY), 0.0, 1.0)
        v = np.sqrt(np.maximum(1.0 - u * u, 0.0))
        # Corners: n·(-p) = n·q = sin(alpha) and n ⊥ e1 (equidistant from -p and q).
        self.corner_p = -u[:, None] * e2 + v[:, None] * e3
        self.corner_m = -u[:, None] * e2 - v[:, None] * e3
        self.e3 = e3

    def part(self, start: int, stop: int) -> "Lens":
        """The lenses of rows ``start..stop`` (a view for one cube of a batch)."""
        out = Lens.__new__(Lens)
        out.N = stop - start
        lo, hi = np.searchsorted(self.idx, [start, stop])
        out.nonempty = self.nonempty[start:stop]
        out.idx = self.idx[lo:hi] - start
        for name in ("a1", "a2", "s", "c", "has_corner", "corner_p", "corner_m", "e3"):
            setattr(out, name, getattr(self, name)[lo:hi])
        return out

    def normals4(self, rows: np.ndarray) -> np.ndarray:
        """(k, 4, 3) the four lens points of §3 (the layout of :func:`lens_normals`) of the given
        rows, which must have non-empty lenses."""
        j = np.searchsorted(self.idx, rows)
        a1, a2, e3, s, c = self.a1[j], self.a2[j], self.e3[j], self.s[j], self.c[j]
        n2 = s * a1 + c * _cross(e3, -a1)   # from -p towards q by pi/2 - alpha
        n3 = s * a2 + c * _cross(e3, a2)    # from q towards -p by pi/2 - alpha
        return np.stack([self.corner_p[j], self.corner_m[j], n2, n3], axis=1)

    def support(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(h, n)``: (N,) ``max_{n in Λ_k} n·tau_k`` (``-inf`` for an empty lens: no
        constraint) and (N, 3) the maximisers (zero rows for empty lenses).

        A positive maximum is the Euclidean distance from tau to the cone
        ``K(p, alpha) + K(-q, alpha)``; ``<= 0`` means tau lies in it.

        Closed form (ALGORITHM.md §2): the maximiser of ``n·tau`` over a spherically convex
        region is its point nearest to ``t = tau/|tau|``: t itself if it lies in the lens, else
        the point of one boundary circle nearest to t if that lies in the other cap, else a
        lens corner.  All candidates are evaluated and the best admissible one is kept.
        """
        h = np.full(self.N, -np.inf)
        n_best = np.zeros((self.N, 3))
        i = self.idx
        if i.size == 0:
            return h, n_best
        tv = np.asarray(tau, dtype=float)[i]
        tn = _norm(tv)
        t = tv / np.maximum(tn, _TINY)[:, None]
        a1, a2, s, c = self.a1, self.a2, self.s, self.c
        t1 = _dot(t, a1)
        t2 = _dot(t, a2)
        cands = [self.corner_p, self.corner_m]
        oks = [self.has_corner, self.has_corner]
        # Nearest point of circle 1 (around a1) to t, admissible if inside cap 2; and vice versa.
        for ta, ca_, cb_ in ((t1, a1, a2), (t2, a2, a1)):
            w = t - ta[:, None] * ca_
            wn = _norm(w)
            nw = s * ca_ + c * (w / np.maximum(wn, _TINY)[:, None])
            cands.append(nw)
            oks.append((wn > 1e-15) & (_dot(nw, cb_) >= s[:, 0] - 1e-14))
        cands.append(t)
        oks.append((tn > 0) & (t1 >= s[:, 0]) & (t2 >= s[:, 0]))
        Cn = np.stack(cands)                      # (5, K, 3)
        vals = np.einsum("mki,ki->mk", Cn, tv)
        vals = np.where(np.stack(oks), vals, -np.inf)
        j = np.argmax(vals, axis=0)
        ar = np.arange(i.size)
        hb = vals[j, ar]
        nb = Cn[j, ar]
        # No admissible candidate only for (anti)parallel p, q with tau along their axis: the
        # lens is then the cap around -p, and every point of its boundary is nearest.
        none = ~np.isfinite(hb)
        if np.any(none):
            a = a1[none]
            helper = np.where(np.abs(a[:, 0:1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
            w = _unit(_cross(a, helper))
            nn = s[none] * a + c[none] * w
            nb[none] = nn
            hb[none] = _dot(nn, tv[none])
        h[i] = hb
        n_best[i] = nb
        return h, n_best


def lens_support(p: np.ndarray, q: np.ndarray, tau: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximise ``n·tau`` over the lens ``Λ = K(-p, pi/2 - alpha) ∩ K(q, pi/2 - alpha)``.

    Returns ``(h, n, nonempty)``, see :meth:`Lens.support`.  ``p``, ``q`` need not be unit.
    """
    p = _unit(np.atleast_2d(np.asarray(p, dtype=float)))
    q = _unit(np.atleast_2d(np.asarray(q, dtype=float)))
    tau = np.atleast_2d(np.asarray(tau, dtype=float))
    p, q, tau = np.broadcast_arrays(p, q, tau)
    lens = Lens(p, q, alpha)
    h, n = lens.support(tau)
    return h, n, lens.nonempty


def exact_error_bisect(b: np.ndarray, c: np.ndarray, tau: np.ndarray, tol: float = 1e-13,
                       max_iter: int = 200) -> np.ndarray:
    """The exact error by bisection on eps of the lens-support membership test (§2).

    Independent of :func:`exact_error` (it uses only :func:`lens_support`); the tests compare the
    two.  ``tau`` is in ``C(eps)`` iff ``max_{n in lens(eps)} n·tau <= 0`` (or the lens is empty).
    """
    b = _unit(np.atleast_2d(np.asarray(b, dtype=float)))
    c = _unit(np.atleast_2d(np.asarray(c, dtype=float)))
    tau = np.atleast_2d(np.asarray(tau, dtype=float))
    b, c, tau = np.broadcast_arrays(b, c, tau)
    N = b.shape[0]
    lo = np.zeros(N)
    hi = 0.5 * ray_angle(b, c)
    h0, _, ne0 = lens_support(b, c, tau, 0.0)
    member0 = (~ne0) | (h0 <= 0.0)
    hi = np.where(member0, 0.0, hi)
    for _ in range(max_iter):
        if np.all(hi - lo <= tol):
            break
        mid = 0.5 * (lo + hi)
        h, _, ne = lens_support(b, c, tau, mid)
        member = (~ne) | (h <= 0.0)
        hi = np.where(member, mid, hi)
        lo = np.where(member, lo, mid)
    return np.where(_norm(tau) > 0, hi, 0.0)


def lens_normals(p: np.ndarray, q: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """The four lens points of ALGORITHM.md §3 for each row with a non-empty lens.

    Returns ``(normals (N, 4, 3), nonempty (N,))``, the four in the order of ``_core.lens_rows``:
    corner with +e3, corner with -e3, the in-plane point at pi/2 - alpha from -p towards q, the
    in-plane point at pi/2 - alpha from q towards -p.  Rows with an empty lens are zero.

    Built directly from the description: a corner is at angle pi/2 - alpha from both -p and q
    (``n·(-p) = n·q = sin alpha``); the in-plane points are great-circle rotations of -p (resp.
    q) about the plane's normal, by pi/2 - alpha.
    """
    p = _unit(np.atleast_2d(np.asarray(p, dtype=float)))
    q = _unit(np.atleast_2d(np.asarray(q, dtype=float)))
    N = p.shape[0]
    cr = _cross(p, q)
    sg = _norm(cr)
    gamma = np.arctan2(sg, _dot(p, q))
    nonempty = (gamma > 2.0 * alpha) & (sg > 0) & (alpha < 0.5 * np.pi)
    out = np.zeros((N, 4, 3))
    if not np.any(nonempty):
        return out, nonempty
    P, Q = p[nonempty], q[nonempty]
    e2 = _unit(P - Q)
    e3 = _unit(cr[nonempty])
    s = np.sin(alpha)
    c = np.cos(alpha)
    sh = 0.5 * _norm(P - Q)  # sin(gamma/2)
    u = np.minimum(s / sh, 1.0)
    v = np.sqrt(np.maximum(1.0 - u * u, 0.0))
    n0 = -u[:, None] * e2 + v[:, None] * e3
    n1 = -u[:, None] * e2 - v[:, None] * e3
    # e3 × p is the unit tangent at p pointing towards q (it equals (q - cos(gamma) p)/sin(gamma)),
    # so rotating -p towards q by pi/2 - alpha gives -p sin(alpha) + (e3 × p) cos(alpha); likewise
    # e3 × q is the unit tangent at q pointing towards -p.
    n2 = -s * P + c * _cross(e3, P)
    n3 = s * Q + c * _cross(e3, Q)
    out[nonempty] = np.stack([n0, n1, n2, n3], axis=1)
    return out, nonempty

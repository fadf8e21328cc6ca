"""Exact signed distance and gradient of points to the cell's obstacle primitives (boxes,
cylinders, spheres), vectorised and compiled; coal is kept for the cell's own checks."""

from __future__ import annotations

import numpy as np

from ..core.jit import njit


def primitive_distance(obstacles, P: np.ndarray, cutoff: float = np.inf, gradient: bool = True):
    """Signed distance (N, O) and gradient (N, O, 3) of world points P (N, 3) to each obstacle.

    ``obstacles``: objects with ``kind`` (box: ``size`` full sides; cylinder: [radius, height]
    along local z, centred; sphere: [radius]) and ``pose`` (4, 4) of the centre in the world
    (``sculpt.robot.collision.Obstacle``). Exact: outside, the Euclidean distance; inside, minus
    the distance to the nearest face. Points farther than ``cutoff`` from an obstacle's bounding
    sphere get that lower bound (and a zero gradient) without the exact computation. Without
    ``gradient`` the second array is None.
    """
    P = np.ascontiguousarray(P, dtype=float).reshape(-1, 3)
    N, O = len(P), len(obstacles)
    D = np.empty((N, O))
    G = np.zeros((N, O, 3)) if gradient else None
    for o, ob in enumerate(obstacles):
        size = np.zeros(3)
        size[:len(ob.size)] = ob.size
        R = np.ascontiguousarray(ob.pose[:3, :3], dtype=float)
        c = np.ascontiguousarray(ob.pose[:3, 3], dtype=float)
        d, g = _primitive_field(P, _KINDS[ob.kind], R, c, size, float(cutoff), gradient)
        D[:, o] = d
        if gradient:
            G[:, o] = g
    return D, G


_KINDS = {"box": 0, "cylinder": 1, "sphere": 2}


@njit(cache=True)
def _primitive_field(P, kind, R, c, size, cutoff, gradient):
    """Signed distance (N,) and its gradient (N, 3) (zeros without ``gradient``) of points P (N, 3)
    to one primitive (``kind`` 0 box of full sides ``size``, 1 cylinder [radius, height] along
    local z, 2 sphere [radius]) centred at c with rotation R: the rules of
    :func:`primitive_distance`, one pass per point."""
    N = len(P)
    D = np.empty(N)
    G = np.zeros((N if gradient else 0, 3))
    if kind == 0:
        bound = 0.5 * np.sqrt(size[0] ** 2 + size[1] ** 2 + size[2] ** 2)
    else:
        bound = np.hypot(size[0], 0.5 * size[1])
    rel = np.empty(3)
    p = np.empty(3)
    q = np.empty(3)
    qp = np.empty(3)
    sgn = np.empty(3)
    g = np.empty(3)
    for n in range(N):
        for k in range(3):
            rel[k] = P[n, k] - c[k]
        nr = np.sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2])
        if kind == 2:
            D[n] = nr - size[0]
            if gradient:
                m = max(nr, 1e-12)
                for k in range(3):
                    G[n, k] = rel[k] / m
            continue
        lb = nr - bound
        if not lb < cutoff:
            D[n] = lb            # a lower bound, far from the primitive: no gradient
            continue
        for k in range(3):       # p = R^T rel: the point in the primitive's frame
            p[k] = R[0, k] * rel[0] + R[1, k] * rel[1] + R[2, k] * rel[2]
            sgn[k] = -1.0 if p[k] < 0 else 1.0
        rad = 0.0
        if kind == 0:
            nk = 3
            for k in range(3):
                q[k] = abs(p[k]) - 0.5 * size[k]
                qp[k] = max(q[k], 0.0)
            out = np.sqrt(qp[0] * qp[0] + qp[1] * qp[1] + qp[2] * qp[2])
        else:
            nk = 2
            rad = np.hypot(p[0], p[1])
            q[0], q[1] = rad - size[0], abs(p[2]) - 0.5 * size[1]
            qp[0], qp[1] = max(q[0], 0.0), max(q[1], 0.0)
            out = np.hypot(qp[0], qp[1])
        kmax = 0
        for k in range(1, nk):
            if q[k] > q[kmax]:
                kmax = k
        inside = out <= 0
        D[n] = q[kmax] if inside else out
        if not gradient:
            continue
        _local_gradient(kind, inside, kmax, out, rad, p, qp, sgn, g)
        for k in range(3):      # back to the world: R g
            G[n, k] = R[k, 0] * g[0] + R[k, 1] * g[1] + R[k, 2] * g[2]
    return D, G


@njit(cache=True, inline="always")
def _local_gradient(kind, inside, kmax, out, rad, p, qp, sgn, g):
    """The gradient g (3,) in the primitive's frame of :func:`_primitive_field`'s distance at the
    point p (3,) of a box (``kind`` 0) or cylinder (1): towards the nearest face ``kmax`` inside,
    along the excess ``qp`` (with signs ``sgn``) over the distance ``out`` outside; ``rad`` is the
    cylinder's radial coordinate of p."""
    if kind == 0:
        for k in range(3):
            g[k] = 0.0
        if inside:
            g[kmax] = sgn[kmax]
        else:
            m = max(out, 1e-12)
            for k in range(3):
                g[k] = qp[k] * sgn[k] / m
        return
    if rad <= 1e-12:
        e0, e1 = 1.0, 0.0
    else:
        e0, e1 = p[0] / rad, p[1] / rad
    if inside:
        if kmax == 0:
            g[0], g[1], g[2] = e0, e1, 0.0
        else:
            g[0], g[1], g[2] = 0.0, 0.0, sgn[2]
    else:
        m = max(out, 1e-12)
        g[0], g[1], g[2] = qp[0] / m * e0, qp[0] / m * e1, qp[1] / m * sgn[2]

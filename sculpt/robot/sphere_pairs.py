"""Gaps between pairs of spheres over many configurations, compiled: the candidates of the
robot's self-collision check (:func:`sculpt.robot.collision.self_clearances`)."""

from __future__ import annotations

import numpy as np

from ..core.jit import njit, prange

#: Configurations one thread measures with one scratch in :func:`_pair_gaps`
CONFIGURATION_BLOCK = 64


def near_sphere_pairs(C: np.ndarray, radii: np.ndarray, pairs: np.ndarray, below: float, least: bool = False):
    """The sphere pairs whose surfaces are closer than ``below`` (m) at each configuration.

    C (T, K, 3) centres, radii (K,), pairs (P, 2) sphere indices. Returns t (M,), p (M,) (row-major
    order) and their gaps |c_i - c_j| - r_i - r_j (M,); with ``least`` also the least gap of each
    configuration (T,) (else None).

    A compiled kernel (:func:`_pair_gaps`) measures every pair of every configuration once and
    keeps the near ones, without temporaries: the head's free motion checks ~10^4 configurations
    of ~1200 pairs per evaluation, so this is one of the optimiser's hot loops. The pairs are
    taken as runs of one sphere against consecutive ones (:func:`_pair_runs`; ``self_pairs`` has
    ~15 per run), whose gaps the kernel computes as vector operations.
    """
    T = C.shape[0]
    if not len(pairs):
        e = np.zeros(0, np.int64)
        return e, e, np.zeros(0), (np.full(T, np.inf) if least else None)
    pi = np.ascontiguousarray(pairs[:, 0], dtype=np.int64)
    pj = np.ascontiguousarray(pairs[:, 1], dtype=np.int64)
    t, p, gap, low = _pair_gaps(np.ascontiguousarray(C, dtype=np.float64), np.asarray(radii, dtype=np.float64),
                                pi, pj, _pair_runs(pi, pj), float(below), bool(least))
    return t, p, gap, (low if least else None)


def _pair_runs(pi: np.ndarray, pj: np.ndarray) -> np.ndarray:
    """(R + 1,) starts of the runs of pairs (pi, pj) with one pi and consecutive pj, and P."""
    new = np.ones(len(pi), bool)
    new[1:] = (pi[1:] != pi[:-1]) | (pj[1:] != pj[:-1] + 1)
    return np.append(np.flatnonzero(new), len(pi)).astype(np.int64)


@njit(cache=True, inline="always")
def _run_gaps(x, y, z, radii, pi, pj, runs, g):
    """Gaps g (P,) of every pair at one configuration, centres x, y, z (K,): per run, sphere
    pi[a] against the consecutive spheres pj[a]..pj[b - 1], on slices (contiguous loads, indices
    known to be non-negative: a vector loop). The operations of |c_a - c_b| - r_a - r_b in its
    order (no fused multiply-add)."""
    for r in range(len(runs) - 1):
        a, b = runs[r], runs[r + 1]
        i, j = pi[a], pj[a]
        xi, yi, zi, ri = x[i], y[i], z[i], radii[i]
        xs, ys, zs, rs, gs = x[j:j + b - a], y[j:j + b - a], z[j:j + b - a], radii[j:j + b - a], g[a:b]
        for m in range(b - a):
            dx = xi - xs[m]
            dy = yi - ys[m]
            dz = zi - zs[m]
            gs[m] = np.sqrt(dx * dx + dy * dy + dz * dz) - ri - rs[m]


@njit(cache=True, parallel=True)
def _pair_gaps(C, radii, pi, pj, runs, below, least):
    """(t, p, gap) of the pairs closer than ``below`` in row-major order, and when ``least`` the
    least gap of each configuration (else ``low`` is left unset). The configurations are
    measured in blocks (one scratch each): every pair once, counting the near ones; the few
    configurations that have some are measured again to write them out."""
    T, K, P = C.shape[0], C.shape[1], len(pi)
    count = np.zeros(T, np.int64)
    low = np.empty(T)
    B = CONFIGURATION_BLOCK
    for blk in prange((T + B - 1) // B):
        x, y, z, g = np.empty(K), np.empty(K), np.empty(K), np.empty(P)
        for t in range(blk * B, min(T, blk * B + B)):
            for k in range(K):
                x[k] = C[t, k, 0]
                y[k] = C[t, k, 1]
                z[k] = C[t, k, 2]
            _run_gaps(x, y, z, radii, pi, pj, runs, g)
            n = 0
            for p in range(P):
                if g[p] < below:
                    n += 1
            count[t] = n
            if least:
                lo = np.inf
                for p in range(P):
                    if g[p] < lo:
                        lo = g[p]
                low[t] = lo
    start = np.zeros(T + 1, np.int64)
    for t in range(T):
        start[t + 1] = start[t] + count[t]
    hit = np.flatnonzero(count)
    ot = np.empty(start[T], np.int64)
    op = np.empty(start[T], np.int64)
    og = np.empty(start[T])
    nh = len(hit)
    for blk in prange((nh + B - 1) // B):
        x, y, z, g = np.empty(K), np.empty(K), np.empty(K), np.empty(P)
        for h in range(blk * B, min(nh, blk * B + B)):
            t = hit[h]
            for k in range(K):
                x[k] = C[t, k, 0]
                y[k] = C[t, k, 1]
                z[k] = C[t, k, 2]
            _run_gaps(x, y, z, radii, pi, pj, runs, g)
            k = start[t]
            for p in range(P):
                if g[p] < below:
                    ot[k] = t
                    op[k] = p
                    og[k] = g[p]
                    k += 1
    return ot, op, og, low

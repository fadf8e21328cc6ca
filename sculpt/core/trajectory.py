"""The trajectory's vocabulary, shared by every stage that reads or writes one.

A trajectory is a list of configurations, each labelled with a segment kind: ``FREE`` (moving
between cuts, out of the clay), ``INTER`` (the approach to a cut and the retract from it) and
``CUT`` (the wire in the clay). The labels are stored as these integers in trajectory.npz and
timed.npz (``segment``).
"""

from __future__ import annotations

import numpy as np

FREE, INTER, CUT = 0, 1, 2
KIND_NAMES = {FREE: "free", INTER: "inter", CUT: "cut"}


def runs(mask: np.ndarray, key: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Maximal runs [start, stop) of True in ``mask`` (K,), in order; with ``key`` (K,), runs
    over which the key is also constant (a run is cut where the key changes)."""
    mask = np.asarray(mask, dtype=bool)
    change = np.zeros(mask.size + 1, dtype=bool)
    change[0] = True
    change[-1] = True
    change[1:-1] = mask[1:] != mask[:-1]
    if key is not None:
        change[1:-1] |= np.asarray(key)[1:] != np.asarray(key)[:-1]
    edges = np.flatnonzero(change)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if mask[a]]

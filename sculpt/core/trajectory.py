"""The trajectory's vocabulary, shared by every stage that reads or writes one.

A trajectory is a list of configurations, each labelled with a segment kind: ``FREE`` (moving
between cuts, out of the clay), ``INTER`` (the approach to a cut and the retract from it) and
``CUT`` (the wire in the clay). The labels are stored as these integers in trajectory.npz and
timed.npz (``segment``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import UserError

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


@dataclass
class Timed:
    """A trajectory sampled at the controller period: the arrays of ``timed.npz`` (shapes: K
    samples, nq joints) that the export and its checks read.

    ``tool_names`` maps ``tool_index`` to tool names (meta ``tools``).
    """

    t: np.ndarray            #: (K,) s
    q: np.ndarray            #: (K, nq) rad
    qd: np.ndarray           #: (K, nq) rad/s
    qdd: np.ndarray          #: (K, nq) rad/s^2
    segment: np.ndarray      #: (K,) 0 free, 1 inter, 2 cut
    cut_id: np.ndarray       #: (K,) -1 off cut
    patch_id: np.ndarray     #: (K,)
    tool_index: np.ndarray   #: (K,)
    tool_names: list[str]
    patch_names: list[str]   #: patch_id -> name
    control_period: float    #: s, the controller's

    @classmethod
    def from_arrays(cls, arrays: dict, meta: dict) -> "Timed":
        tools = [t["name"] if isinstance(t, dict) else str(t) for t in meta["tools"]]
        return cls(
            t=np.asarray(arrays["t"], dtype=float), q=np.asarray(arrays["q"], dtype=float),
            qd=np.asarray(arrays["qd"], dtype=float), qdd=np.asarray(arrays["qdd"], dtype=float),
            segment=np.asarray(arrays["segment"]).astype(np.int64),
            cut_id=np.asarray(arrays["cut_id"]).astype(np.int64),
            patch_id=np.asarray(arrays["patch_id"]).astype(np.int64),
            tool_index=np.asarray(arrays["tool_index"]).astype(np.int64),
            tool_names=tools, patch_names=list(meta["patch_names"]),
            control_period=float(meta["control_period_s"]),
        )

    @property
    def K(self) -> int:
        return int(self.t.size)

    def validate(self, nq: int, file=None) -> None:
        """Shapes and basic sanity (finite, strictly increasing time); UserError otherwise."""
        K = self.K
        if K < 2:
            raise UserError(f"expected at least 2 samples, found {K}", file=file, field="t")
        for name in ("q", "qd", "qdd"):
            a = getattr(self, name)
            if a.shape != (K, nq):
                raise UserError(f"expected shape ({K}, {nq}) for the cell's {nq} joints, found {a.shape}",
                                file=file, field=name)
            if not np.all(np.isfinite(a)):
                raise UserError("contains NaN or infinite values", file=file, field=name)
        for name in ("segment", "cut_id", "patch_id", "tool_index"):
            if getattr(self, name).shape != (K,):
                raise UserError(f"expected shape ({K},), found {getattr(self, name).shape}", file=file, field=name)
        if not np.all(np.isfinite(self.t)) or np.any(np.diff(self.t) <= 0):
            raise UserError("sample times must be finite and strictly increasing", file=file, field="t")
        bad = (self.tool_index < 0) | (self.tool_index >= len(self.tool_names))
        if bad.any():
            raise UserError(f"tool_index {int(self.tool_index[bad][0])} out of range of meta tools "
                            f"({len(self.tool_names)})", file=file, field="tool_index")


#: largest table turn (rad) between the configurations checked while the table turns at a stop
TURN_STEP_RAD = np.radians(2.0)


def turn_configurations(q: np.ndarray, turns: list, step: float = TURN_STEP_RAD):
    """The configurations (M, nq) the cell passes while the table turns at stops: per turn
    (stop point t, table angle from, to), the arm at q[t] and the table from the one angle to the
    other, every ``step`` rad and both ends; and the stop point of each (M,)."""
    Q, at = [], []
    for t, a0, a1 in turns:
        n = max(2, int(np.ceil(abs(a1 - a0) / step)) + 1)
        x = np.repeat(q[t][None], n, axis=0)
        x[:, -1] = np.linspace(a0, a1, n)
        Q.append(x)
        at += [t] * n
    if not Q:
        return np.zeros((0, q.shape[1])), np.zeros(0, np.int64)
    return np.concatenate(Q), np.array(at, np.int64)

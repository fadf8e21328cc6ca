"""Join per-patch trajectories into the trajectory of the whole job (Section 5, Fig. 12).

Patches are optimised one after the other on a workpiece that the earlier patches have already cut
(:func:`.patch.optimise_patches` with ``only``), and every patch's trajectory starts and ends at the
rest configuration. So the patches of a job can be optimised as separate runs (in parallel: a
patch's optimisation needs only *which* patches come before it, not their trajectories) and joined
afterwards: in patch-id order, each part after the first without its first row, the rest point it
shares with the part before (as :func:`.patch.optimise_patches` joins them). The joined trajectory
is the one the whole run gives, bit for bit.

:func:`merge_parts` checks that the parts belong together before joining anything: every part is
of one patch, feasible, and carries exactly the meta the run of that patch on the same inputs
writes (same mesh, poses, cell, tools, joint names, settings); no patch is in two parts; every
patch that has paths is in one. Its report entries are moved to the points of the joined
trajectory. File names enter only as the ``source`` labels of error messages.

:func:`patch_inputs_sha256` fingerprints what one patch's optimisation reads, so that a part whose
own inputs did not change (another patch's paths did) can be kept instead of optimised again. It
must list everything :func:`.patch.optimise_patches` reads for ``only=[patch]``; the merge test
(parts equal the whole run) and its reuse case check that.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..core.artefacts import canonical_json, sha256_arrays
from ..core.errors import UserError

#: Meta fields compared first, so that a part of another job is refused by the field that says why.
_FIRST = ("schema", "version", "mesh_sha256", "poses_sha256", "cell_sha256", "inputs", "patch_names",
          "joint_names", "tools", "params", "sculpt_version")


@dataclass
class Part:
    """One per-patch trajectory and its optimise report.

    meta, arrays : the ``sculpt.trajectory`` meta dict and arrays (``q`` (T, nq) rad, ``segment``,
        ``cut_id``, ``patch_id``, ``tool_index`` (T,), ``tool_position`` (T, 3) m, ``tool_rotation``
        (T, 3, 3), optionally ``stop`` (T,) bool)
    report : its ``sculpt.optimise-report`` document (None: missing, refused by :func:`merge_parts`)
    source, report_source : where they came from, for error messages only
    """
    source: str
    meta: dict
    arrays: dict
    report: dict
    report_source: str


@dataclass
class Merged:
    arrays: dict           # the joined trajectory arrays, names as in a Part
    patches: list          # per patch: its report entry, trajectory points moved to the joined rows
    patch_ids: list        # patch ids in trajectory order
    seconds: float         # sum of the parts' optimisation seconds


def patches_with_paths(path_patch: np.ndarray) -> list[int]:
    """Patch ids that have paths (poses.npz ``path_patch`` (P,)), in the order they are optimised."""
    return sorted({int(p) for p in np.asarray(path_patch)})


def patch_inputs_sha256(V: np.ndarray, F: np.ndarray, face_label: np.ndarray, patch_faces: np.ndarray,
                        patch_id: int, patch_name: str, poses: dict, cell: dict, sculpt_version: str,
                        pedestal: dict | None = None) -> str:
    """sha256 of everything the optimisation of patch ``patch_id`` alone reads.

    That is what :func:`.patch.optimise_patches` with ``only=[patch_id]`` reads: the mesh (V (V, 3) m,
    F (F, 3)); ``face_label`` (F,), which says what the patches cut before this one removed; which
    patches those are (the ids with paths below ``patch_id``); the patch's overlapped faces
    ``patch_faces`` (its row of the patches.npz CSR); the indices, TCP poses, roughing offsets and
    tool names of its paths (``poses`` as for ``optimise_patches``); ``cell``, the loaded cell.json
    with its defaults filled (robot, tools, obstacles, settings; without the loader's private keys);
    the sculpt version; a pedestal's stem (patches.npz ``meta.pedestal``, part of the clay), when
    the model stands on one. Two runs with the same value write the same trajectory, whatever else in
    the poses (the other patches' paths) changed.
    """
    off, pp = np.asarray(poses["path_offsets"]), np.asarray(poses["path_patch"])
    ks = [k for k in range(len(pp)) if pp[k] == patch_id and off[k + 1] > off[k]]
    rows = np.concatenate([np.arange(off[k], off[k + 1]) for k in ks]) if ks else np.zeros(0, np.int64)
    roughing = np.asarray(poses.get("path_offset", np.zeros(len(pp))), np.float64)
    arrays = sha256_arrays(np.asarray(V, np.float64), np.asarray(F, np.int64), np.asarray(face_label, np.int64),
                           np.asarray(patch_faces, np.int64), np.asarray(ks, np.int64),
                           np.asarray([off[k + 1] - off[k] for k in ks], np.int64),
                           np.asarray(poses["position"], np.float64)[rows],
                           np.asarray(poses["rotation"], np.float64)[rows],
                           roughing[np.asarray(ks, np.int64)])
    doc = {"arrays": arrays, "patch_id": int(patch_id), "patch_name": patch_name,
           "cut_before": [p for p in patches_with_paths(pp) if p < patch_id],
           "tools": [poses["path_tool_name"][k] for k in ks], "cell": cell,
           "sculpt_version": sculpt_version}
    if pedestal is not None:
        doc["pedestal"] = pedestal
    return hashlib.sha256(canonical_json(doc).encode()).hexdigest()


def _same(a, b) -> bool:
    """Equal as JSON values (so 1 != true, and key order does not matter)."""
    return canonical_json(a) == canonical_json(b)


_MISSING = object()


def _difference(have, want, path: str):
    """(dotted path, value, wanted value) of the first difference of two JSON values, or None."""
    if isinstance(have, dict) and isinstance(want, dict):
        for k in sorted(set(have) | set(want)):
            d = _difference(have.get(k, _MISSING), want.get(k, _MISSING), f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(have, list) and isinstance(want, list) and len(have) == len(want):
        for i, (a, b) in enumerate(zip(have, want)):
            d = _difference(a, b, f"{path}[{i}]")
            if d:
                return d
        return None
    if have is _MISSING or want is _MISSING or not _same(have, want):
        return path, have, want
    return None


def meta_difference(have: dict, want: dict, ignore=()) -> tuple | None:
    """The first field where the meta ``have`` differs from ``want``, as (top-level field, dotted path
    of the difference, its value, the wanted value) (``<missing>`` for an absent one); None when
    they agree on every field but those in ``ignore``. Fields of :data:`_FIRST` are compared first,
    so that a file of another job is told by the field that says why."""
    keys = [k for k in _FIRST if k in want or k in have]
    keys += sorted((set(want) | set(have)) - set(keys))
    for k in keys:
        if k in ignore:
            continue
        d = _difference(have.get(k, _MISSING), want.get(k, _MISSING), k)
        if d:
            show = ["<missing>" if v is _MISSING else str(v) for v in d[1:]]
            return (k, d[0], *show)
    return None


def reuse_difference(old_meta: dict, meta: dict, report: dict, patch: str, points: int, mismatch: str):
    """Why a part written before (its meta ``old_meta``, its report ``report``, ``points``
    trajectory points) is not the one this run of patch ``patch`` would write (``meta``): as
    :func:`meta_difference` gives it, or ("report", ``mismatch``) when the report is not of that
    part; None when it can be kept. The files of the job may differ (other patches' paths),
    what this patch's optimisation reads not."""
    changed = meta_difference(old_meta, meta, ignore=("inputs", "poses_sha256", "cell_sha256"))
    if changed is None and not ([p.get("name") for p in report["patches"]] == [patch]
                                and report["trajectory_points"] == points):
        changed = ("report", mismatch)
    return changed


def _check_meta(part: Part, expected: dict) -> None:
    d = meta_difference(part.meta, expected)
    if d:
        field, path, have, want = d
        cut = lambda v: v if len(v) <= 70 else v[:67] + "..."  # noqa: E731
        raise UserError(f"{path} is {cut(have)}, this job's is {cut(want)} (a part of other inputs, settings or "
                        f"sculpt version: remove it and optimise the patch again)", file=part.source, field=field)


def merge_parts(parts: list[Part], patch_names: list[str], required: list[int],
                expected_meta: Callable[[str], dict]) -> Merged:
    """Check the per-patch parts of one job and join them in patch-id order.

    patch_names : patch id -> name (patches.npz meta)
    required : patch ids that have paths (:func:`patches_with_paths`): each must be in exactly one part
    expected_meta : patch name -> the trajectory meta that the run of that patch alone on this job's
        inputs writes (a part must carry exactly this meta)

    Raises :class:`UserError` naming the file and field of the first part that does not belong.
    """
    by_patch: dict[int, Part] = {}
    for part in parts:
        names = part.meta.get("patches_optimised")
        if not isinstance(names, list) or len(names) != 1:
            raise UserError(f"a part holds the trajectory of one patch, this file has patches {names}",
                            file=part.source, field="patches_optimised")
        name = names[0]
        if part.meta.get("feasible") is not True:
            raise UserError(f"the trajectory of patch {name!r} breaks hard constraints (feasible: "
                            f"{part.meta.get('feasible')}); an infeasible part is never merged",
                            file=part.source, field="feasible")
        if name not in patch_names:
            raise UserError(f"unknown patch {name!r}: the job has {', '.join(patch_names)}",
                            file=part.source, field="patches_optimised")
        _check_meta(part, expected_meta(name))
        pid = patch_names.index(name)
        if pid not in required:
            raise UserError(f"patch {name!r} has no paths in this job's poses", file=part.source,
                            field="patches_optimised")
        if pid in by_patch:
            raise UserError(f"patch {name!r} is also in {by_patch[pid].source}: patches of the parts must not "
                            f"overlap", file=part.source, field="patches_optimised")
        ids = np.asarray(part.arrays["patch_id"])
        if len(ids) < 2 or np.any(ids != pid):
            raise UserError(f"patch_id must be {pid} ({name!r}) on every point of its part", file=part.source,
                            field="patch_id")
        _check_report(part, name, len(ids))
        by_patch[pid] = part
    missing = [patch_names[p] for p in required if p not in by_patch]
    if missing:
        raise UserError(f"no part for patch{'es' if len(missing) > 1 else ''} {', '.join(map(repr, missing))} "
                        f"(every patch with paths needs one)", field="--merge")
    order = sorted(by_patch)
    # a part of a trajectory without ``stop`` (an older part kept by --reuse) has no stops
    if any("stop" in by_patch[p].arrays for p in order):
        for p in order:
            a = by_patch[p].arrays
            if "stop" not in a:
                by_patch[p].arrays = {**a, "stop": np.zeros(len(a["q"]), bool)}
    keys = sorted(by_patch[order[0]].arrays) if order else []
    rows = {k: [] for k in keys}
    patches, seconds, n = [], 0.0, 0
    for i, pid in enumerate(order):
        part = by_patch[pid]
        start = 0 if i == 0 else 1                       # consecutive patches share the rest point
        if i and not np.array_equal(part.arrays["q"][0], rows["q"][-1][-1]):
            raise UserError(f"starts at another configuration than {by_patch[order[i - 1]].source} ends at "
                            f"(consecutive parts share the rest point)", file=part.source, field="q")
        if set(part.arrays) != set(keys):
            raise UserError(f"arrays {sorted(part.arrays)} differ from {keys}", file=part.source, field="arrays")
        for k in keys:
            rows[k].append(np.asarray(part.arrays[k])[start:])
        base = n - start                                  # joined row of the part's first row
        n += len(part.arrays["q"]) - start
        for doc in part.report["patches"]:
            patches.append(_moved(doc, base))
        seconds += float(part.report["seconds"])
    arrays = {k: np.concatenate(v) for k, v in rows.items()}
    return Merged(arrays, patches, order, seconds)


def _check_report(part: Part, name: str, points: int) -> None:
    rep = part.report
    if rep is None:
        raise UserError(f"the report of part {part.source} is missing (written beside it with the part)",
                        file=part.report_source, field="--merge")
    if rep.get("inputs") != part.meta.get("inputs"):
        raise UserError(f"is the report of other inputs than {part.source}", file=part.report_source, field="inputs")
    got = [p.get("name") for p in rep.get("patches", [])]
    if got != [name]:
        raise UserError(f"reports patches {got}, {part.source} holds {name!r}", file=part.report_source,
                        field="patches")
    if rep.get("trajectory_points") != points or rep.get("feasible") is not True:
        raise UserError(f"reports {rep.get('trajectory_points')} trajectory points (feasible "
                        f"{rep.get('feasible')}), {part.source} has {points} (feasible): not its report",
                        file=part.report_source, field="trajectory_points")


def _moved(doc: dict, base: int) -> dict:
    """A patch's report entry with its trajectory point indices moved by ``base`` rows."""
    out = dict(doc)
    out["figures"] = {k: ({**f, "point": f["point"] + base} if "point" in f else dict(f))
                      for k, f in doc["figures"].items()}
    out["failures"] = [{**f, "point": f["point"] + base} for f in doc["failures"]]
    return out

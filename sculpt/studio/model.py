"""The studio's state: one design.json as the sculptor edits it, with undo.

:class:`DesignModel` holds exactly what the user set (no schema defaults:
those are filled by the loaders when a step runs), so that saving writes only
the user's choices. Every editing method changes the document, records the
previous one for :meth:`DesignModel.undo`, and never leaves it invalid in
shape (a stroke always has at least one point). Points are ``[x, y, z]`` in
the mesh's own coordinates and units, as design.json stores them.

The document is written with a stable key order: top-level and per-patch
fields in the order the schema lists them, strokes as ``patch`` then
``points``, a style's ``kind`` first; patch names keep the order they were
added in.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field

#: top-level fields of design.json in the schema's order (schemas/design.v1.schema.json)
TOP_LEVEL_ORDER = ("schema", "version", "mesh", "units", "scale", "fit_size", "up", "up_tilt_deg", "placement",
                   "base_height_mm", "pedestal", "fill_holes_fraction", "overlap_rings", "snap_tolerance_mm",
                   "geodesic", "strokes", "patches", "patch_order", "tool")
#: per-patch fields in the schema's order ($defs.patch)
PATCH_ORDER = ("corners", "corner_tolerance_mm", "distribution", "n_paths", "spacing_mm", "min_overlap", "step_mm",
               "max_normal_turn_deg", "max_frame_turn_deg_per_mm", "tangent_smoothing_mm", "path_order", "style",
               "blade", "tool", "lead_deg", "tilt_deg", "realign")
#: the patch entry whose settings every patch inherits
ALL_PATCHES = "*"
#: the style parameter that aligns the strokes, for the style kinds that have one ($defs.style); a
#: stipple's scoops follow it only with direction "aligned"
ALIGNMENT_FIELD = {"short-stroke": "alignment", "stipple": "align"}
#: edits kept for undo (a design is a few kB; a long session stays small)
UNDO_DEPTH = 200


def _ordered(d: dict, order: tuple) -> dict:
    """``d`` with the keys of ``order`` first, in that order, then the rest in their own order."""
    out = {k: d[k] for k in order if k in d}
    out.update((k, v) for k, v in d.items() if k not in out)
    return out


def _point(p) -> list[float]:
    x, y, z = (float(c) for c in p)
    return [x, y, z]


@dataclass
class DesignModel:
    """design.json as the user set it (a plain dict, no defaults) and the edits done to it."""

    doc: dict
    _undo: list = field(default_factory=list, repr=False)
    _redo: list = field(default_factory=list, repr=False)

    # ------------------------------------------------------------------ construction

    @classmethod
    def empty(cls, mesh: str) -> DesignModel:
        """A new design of the mesh file ``mesh`` (a name relative to the design's folder)."""
        return cls({"schema": "sculpt.design", "version": 1, "mesh": mesh})

    @classmethod
    def from_json(cls, doc: dict) -> DesignModel:
        """A model of a parsed design.json (already checked against the schema by the caller)."""
        return cls(copy.deepcopy(doc))

    def to_json(self) -> dict:
        """The document to write, keys in the stable order (a copy)."""
        doc = _ordered(copy.deepcopy(self.doc), TOP_LEVEL_ORDER)
        if "strokes" in doc:
            doc["strokes"] = [_ordered(s, ("patch", "points")) for s in doc["strokes"]]
        if "patches" in doc:
            doc["patches"] = {name: self._ordered_patch(p) for name, p in doc["patches"].items()}
        return doc

    @staticmethod
    def _ordered_patch(p: dict) -> dict:
        p = _ordered(p, PATCH_ORDER)
        if isinstance(p.get("style"), dict):
            p["style"] = _ordered(p["style"], ("kind",))
        if isinstance(p.get("distribution"), dict):
            p["distribution"] = _ordered(p["distribution"], ("kind",))
        return p

    def dumps(self) -> str:
        """The text of design.json (two-space indent, as the examples are written)."""
        return json.dumps(self.to_json(), indent=2) + "\n"

    # ------------------------------------------------------------------ reading

    @property
    def strokes(self) -> list[dict]:
        return self.doc.get("strokes", [])

    def stroke_points(self, s: int) -> list[list[float]]:
        return self.strokes[s]["points"]

    def patch_entry(self, name: str) -> dict:
        """The settings the user gave patch ``name`` (empty when none; a copy)."""
        return copy.deepcopy(self.doc.get("patches", {}).get(name, {}))

    def patch_names_of_strokes(self) -> list[str | None]:
        return [s.get("patch") for s in self.strokes]

    def all_points(self) -> list[tuple[int, int, list[float]]]:
        """Every stroke point as (stroke, index, point)."""
        return [(s, i, p) for s, st in enumerate(self.strokes) for i, p in enumerate(st["points"])]

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    # ------------------------------------------------------------------ editing

    def _edit(self) -> dict:
        """Record the document before an edit; return the document to change."""
        self._undo.append(copy.deepcopy(self.doc))
        del self._undo[:-UNDO_DEPTH]
        self._redo.clear()
        return self.doc

    def _stroke(self, s: int) -> dict:
        if not 0 <= s < len(self.strokes):
            raise IndexError(f"no stroke {s} (the design has {len(self.strokes)})")
        return self.strokes[s]

    def add_stroke(self, point, patch: str | None = None) -> int:
        """Start a stroke at ``point`` (optionally of patch ``patch``); returns its index."""
        stroke = {"patch": patch, "points": [_point(point)]} if patch else {"points": [_point(point)]}
        self._edit().setdefault("strokes", []).append(stroke)
        return len(self.strokes) - 1

    def add_point(self, s: int, point, at: int | None = None) -> int:
        """Insert ``point`` into stroke ``s`` at index ``at`` (default: its end); returns the index."""
        pts = self._stroke(s)["points"]
        at = len(pts) if at is None else at
        if not 0 <= at <= len(pts):
            raise IndexError(f"stroke {s} has {len(pts)} points, cannot insert at {at}")
        self._edit()
        self.strokes[s]["points"].insert(at, _point(point))
        return at

    def move_point(self, s: int, i: int, point) -> None:
        pts = self._stroke(s)["points"]
        if not 0 <= i < len(pts):
            raise IndexError(f"stroke {s} has no point {i}")
        self._edit()
        self.strokes[s]["points"][i] = _point(point)

    def delete_point(self, s: int, i: int) -> None:
        """Remove point ``i`` of stroke ``s``; a stroke left without points is removed."""
        pts = self._stroke(s)["points"]
        if not 0 <= i < len(pts):
            raise IndexError(f"stroke {s} has no point {i}")
        doc = self._edit()
        del doc["strokes"][s]["points"][i]
        if not doc["strokes"][s]["points"]:
            self._drop_stroke(doc, s)

    def delete_stroke(self, s: int) -> None:
        self._stroke(s)
        self._drop_stroke(self._edit(), s)

    @staticmethod
    def _drop_stroke(doc: dict, s: int) -> None:
        del doc["strokes"][s]
        if not doc["strokes"]:
            del doc["strokes"]

    def name_patch(self, s: int, name: str | None) -> None:
        """Say which patch stroke ``s`` grows (None or '': unnamed, the decomposition names it)."""
        if name == ALL_PATCHES:
            raise ValueError("'*' holds the settings of every patch; name the patch otherwise")
        self._stroke(s)
        stroke = self._edit()["strokes"][s]
        if name:
            self.strokes[s] = _ordered({**stroke, "patch": name}, ("patch", "points"))
        else:
            stroke.pop("patch", None)

    def rename_patch(self, old: str, new: str) -> None:
        """Rename a patch everywhere: its strokes, its settings and the cutting order."""
        if not new or new == ALL_PATCHES:
            raise ValueError(f"cannot rename a patch to {new!r}")
        doc = self._edit()
        for st in doc.get("strokes", []):
            if st.get("patch") == old:
                st["patch"] = new
        pats = doc.get("patches")
        if pats and old in pats:
            doc["patches"] = {(new if k == old else k): v for k, v in pats.items()}
        if doc.get("patch_order"):
            doc["patch_order"] = [new if n == old else n for n in doc["patch_order"]]

    def set_patch(self, name: str, key: str, value) -> None:
        """Set one field of patch ``name`` (or of '*'); ``value`` None removes it (its default applies)."""
        if key not in PATCH_ORDER:
            raise KeyError(f"no patch setting {key!r}")
        doc = self._edit()
        pats = doc.setdefault("patches", {})
        entry = pats.setdefault(name, {})
        if value is None:
            entry.pop(key, None)
        else:
            entry[key] = copy.deepcopy(value)
        if not entry:
            del pats[name]
        if not pats:
            del doc["patches"]

    def set_style(self, name: str, kind: str, **params) -> None:
        """The style of patch ``name``: its kind and only the parameters given (None ones are left out)."""
        style = {"kind": kind, **{k: v for k, v in params.items() if v is not None}}
        self.set_patch(name, "style", style)

    def style(self, name: str) -> dict | None:
        """The style the user gave patch ``name`` (a copy), or None."""
        return self.patch_entry(name).get("style")

    def alignment(self, name: str) -> str | None:
        """The alignment map of patch ``name``'s strokes (radial, contour, field), or None when unset."""
        style = self.style(name) or {}
        key = ALIGNMENT_FIELD.get(style.get("kind"))
        if key is None or (style["kind"] == "stipple" and style.get("direction") != "aligned"):
            return None
        return style.get(key)

    def set_style_kind(self, name: str, kind: str) -> None:
        """The style kind of patch ``name``: the same kind keeps its parameters; another kind starts
        without any but the alignment, when both kinds have one."""
        old = self.style(name) or {}
        if old.get("kind") == kind:
            return
        alignment = self.alignment(name)
        self.set_style(name, kind)
        if alignment is not None and kind in ALIGNMENT_FIELD:
            self.set_alignment(name, alignment)
            self._undo.pop()                    # one edit for the user

    def set_alignment(self, name: str, alignment: str | None) -> None:
        """The alignment map of patch ``name``'s strokes or scoops; None: the default (random scoops)."""
        style = self.style(name)
        kind = (style or {}).get("kind")
        if kind not in ALIGNMENT_FIELD:
            if alignment is None:
                return
            raise ValueError(f"the style {kind or 'isoline'} has no alignment (short-stroke and stipple have)")
        key = ALIGNMENT_FIELD[kind]
        style.pop(key, None)
        if kind == "stipple":
            style.pop("direction", None)
        if alignment is not None:
            style.update({"direction": "aligned", key: alignment} if kind == "stipple" else {key: alignment})
        self.set_patch(name, "style", _ordered(style, ("kind",)))

    def set_corners(self, name: str, corners) -> None:
        """The four cutting points of a patch (mesh coordinates), or None for the automatic ones."""
        if corners is not None:
            corners = [_point(c) for c in corners]
            if len(corners) != 4:
                raise ValueError(f"expected 4 corners, found {len(corners)}")
        self.set_patch(name, "corners", corners)

    def set_field(self, key: str, value) -> None:
        """Set a top-level field (tool, overlap_rings, fit_size ...); None removes it."""
        if key not in TOP_LEVEL_ORDER or key in ("schema", "version", "strokes", "patches"):
            raise KeyError(f"not a settable design field: {key!r}")
        doc = self._edit()
        if value is None:
            doc.pop(key, None)
        else:
            doc[key] = copy.deepcopy(value)

    def replace_strokes(self, strokes: list[dict]) -> None:
        """All strokes at once (a proposal the user then edits): one undo step."""
        doc = self._edit()
        if strokes:
            doc["strokes"] = [_ordered({**({"patch": s["patch"]} if s.get("patch") else {}),
                                        "points": [_point(p) for p in s["points"]]}, ("patch", "points"))
                              for s in strokes]
        else:
            doc.pop("strokes", None)

    # ------------------------------------------------------------------ history

    def undo(self) -> bool:
        """Go back one edit; False when there is none."""
        if not self._undo:
            return False
        self._redo.append(self.doc)
        self.doc = self._undo.pop()
        return True

    def redo(self) -> bool:
        if not self._redo:
            return False
        self._undo.append(self.doc)
        self.doc = self._redo.pop()
        return True

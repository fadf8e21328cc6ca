"""Field reference of the user inputs, generated from their JSON Schemas.

The README's reference of design.json and cell.json is this module's output
(``make docs`` writes it between markers; a test fails when it is stale), so
the documentation cannot drift from what the loader accepts.
"""

from __future__ import annotations

import json

from .artefacts import load_schema

BEGIN = "<!-- BEGIN GENERATED REFERENCE (make docs) -->"
END = "<!-- END GENERATED REFERENCE -->"


def _type(s: dict, root: dict) -> str:
    if "$ref" in s:
        name = s["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{_anchor(root, name)})"
    if "const" in s:
        return f"`{json.dumps(s['const'])}`"
    if "enum" in s:
        return " \\| ".join(f"`{json.dumps(v)}`" for v in s["enum"])
    if "oneOf" in s:
        return " or ".join(_type(x, root) for x in s["oneOf"])
    t = s.get("type", "")
    if isinstance(t, list):
        t = " or ".join(t)
    if t == "array" and isinstance(s.get("items"), dict):
        inner = _type(s["items"], root)
        n = ""
        if s.get("minItems") is not None and s.get("minItems") == s.get("maxItems"):
            n = f"{s['minItems']} x "
        return f"array of {n}{inner}"
    return t or "any"


def _anchor(root: dict, name: str) -> str:
    return f"{root['$id'].split(':')[-1].split('.')[0]}-{name}".lower()


def _limits(s: dict) -> str:
    out = []
    for key, sym in (("minimum", ">="), ("exclusiveMinimum", ">"), ("maximum", "<="), ("exclusiveMaximum", "<")):
        if key in s:
            out.append(f"{sym} {s[key]}")
    return ", ".join(out)


def _rows(props: dict, required: list, root: dict) -> list[str]:
    rows = ["| field | type | default | description |", "|---|---|---|---|"]
    for name, s in props.items():
        if s is True:
            continue
        default = f"`{json.dumps(s['default'])}`" if "default" in s else ("required" if name in required else "")
        desc = s.get("description", "")
        lim = _limits(s)
        if lim:
            desc = f"{desc} ({lim})" if desc else f"({lim})"
        rows.append(f"| `{name}` | {_type(s, root)} | {default} | {desc.replace('|', '/')} |")
    return rows


def _conditional(s: dict, root: dict) -> list[str]:
    """Rows for kind-dependent fields (allOf of if/then on a const ``kind``)."""
    out = []
    for part in s.get("allOf", []):
        cond = part.get("if", {}).get("properties", {}).get("kind", {}).get("const")
        then = part.get("then", {})
        props = {k: v for k, v in then.get("properties", {}).items() if v is not True}
        if cond is None:
            continue
        out.append("")
        out.append(f"With `kind: \"{cond}\"`:" + ("" if props else " no further fields."))
        if props:
            out.append("")
            out.extend(_rows(props, then.get("required", []), root))
    return out


def reference(schema: str, version: int = 1, title: str | None = None) -> str:
    """Markdown reference of one input schema: its top-level fields, then each ``$defs`` entry."""
    root = load_schema(schema, version)
    lines = [f"### {title or root.get('title', schema)}", "", root.get("description", ""), ""]
    lines += _rows(root.get("properties", {}), root.get("required", []), root)
    for name, s in root.get("$defs", {}).items():
        props = s.get("properties", {})
        if not props and "allOf" not in s:
            continue
        lines += ["", f"<a id=\"{_anchor(root, name)}\"></a>", f"#### {schema.split('.')[-1]}: `{name}`", ""]
        if s.get("description"):
            lines += [s["description"], ""]
        lines += _rows(props, s.get("required", []), root)
        lines += _conditional(s, root)
    return "\n".join(lines).rstrip() + "\n"


def readme_section() -> str:
    """The whole generated block of the README, markers included."""
    body = reference("sculpt.design") + "\n" + reference("sculpt.cell")
    return f"{BEGIN}\n\n{body}\n{END}"


def splice(readme_text: str) -> str:
    """README text with its generated block replaced (or appended when missing)."""
    block = readme_section()
    if BEGIN in readme_text and END in readme_text:
        head, rest = readme_text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        return head + block + tail
    return readme_text.rstrip() + "\n\n" + block + "\n"

"""Argument helpers shared by the stage modules (paths, outputs, reports)."""

from __future__ import annotations

from pathlib import Path


def add_input(parser, flag: str, what: str, required: bool = True) -> None:
    parser.add_argument(flag, required=required, metavar="FILE", help=what)


def add_output(parser, what: str, default: str | None = None) -> None:
    parser.add_argument("-o", "--output", required=default is None, default=default, metavar="FILE",
                        help=what)


def beside(output, name: str) -> Path:
    """A secondary file (report, log) in the folder of the primary output."""
    return Path(output).parent / name


def load_stable(path, load):
    """``load(path)`` of a file a library reads by name, with the sha256 of the bytes it read:
    the file is hashed before and after, and one that changed meanwhile is refused (the
    fingerprint a stage records must be of what it loaded)."""
    from sculpt.core.artefacts import sha256_file
    from sculpt.core.errors import UserError

    path = Path(path)
    try:
        before = sha256_file(path)
    except OSError:
        before = None  # the loader says what is wrong with the file
    value = load(path)
    if before is None or sha256_file(path) != before:
        raise UserError("the file changed while it was read: run the stage again", file=path)
    return value, before

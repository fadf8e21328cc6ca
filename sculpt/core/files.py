"""Files on disk: temp files named by their writer, atomic replacement, inputs read once.

Every file sculpt writes goes through a temp file beside it and a rename, so
that a crash or a kill leaves the old file or the new one, never a part; the
temp file's name carries the writer's process id, so that a later run can
remove what a killed run left without touching the temp file of a writer
still at work in the same folder.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

from .errors import UserError

#: How a temp file is named: ``.<final name>.<pid of the writer>-<random>.tmp`` beside the final
#: file, so that a later writer can tell a live writer's temp file from one a killed run left.
_TEMP = re.compile(r"\.(?P<name>.+)\.(?P<pid>\d+)-[a-z0-9_]+\.tmp")


def write_temp(path, data: bytes) -> Path:
    """Write ``data`` to a new temp file beside ``path`` (flushed to disk); return its path.

    The folders on the way are made; on any failure the temp file is removed and the
    ``OSError`` raised.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's live process
    return True


def remove_stale_temps(path) -> list[Path]:
    """Remove the temp files of ``path`` that no live process is writing (left by a killed run).

    A temp file of a live writer is kept: two writers may share a folder. Returns the removed files.
    """
    path = Path(path)
    removed = []
    try:
        candidates = sorted(path.parent.glob(f".{glob_escape(path.name)}.*.tmp"))
    except OSError:
        return removed
    for tmp in candidates:
        m = _TEMP.fullmatch(tmp.name)
        if m is not None and m.group("name") == path.name and _alive(int(m.group("pid"))) \
                and int(m.group("pid")) != os.getpid():
            continue
        try:
            tmp.unlink()
            removed.append(tmp)
        except OSError:
            pass
    return removed


def glob_escape(name: str) -> str:
    """``name`` with the glob metacharacters quoted."""
    return re.sub(r"([*?\[])", r"[\1]", name)


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temp file in the same folder and a rename.

    A crash or kill leaves either the old file or the new one, never a part.
    """
    tmp = write_temp(path, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_bytes(path, what: str = "file") -> bytes:
    """The bytes of an input file, read once; a missing or unreadable file is a :class:`UserError`."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{what} not found", file=path) from None
    except IsADirectoryError:
        raise UserError(f"expected a {what}, found a folder", file=path) from None
    except OSError as e:
        raise UserError(f"cannot read {what}: {e.strerror or e.__class__.__name__}", file=path) from None

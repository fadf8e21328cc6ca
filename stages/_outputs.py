"""A stage's outputs as one set: checked before the work, written together, replaced together.

A run of a stage writes a primary artefact (the file ``-o`` names, make's
target) and files beside it (its report; the export's further programs, index
and log; the simulation's fidelity and preview). :class:`OutputSet` is the one
way a stage writes them:

* every output path is checked against the stage's inputs and the file system
  when the set is made, before the work (:func:`check_output`);
* every member is encoded (and validated) before the first byte is written;
  then each goes to a temp file beside its final name, and only when all of
  them are on disk are they renamed, the secondaries first and the primary
  last, while the folder is locked against another writer's renames;
* one member, the manifest (the report), records the sha256 of every other
  member (``outputs_sha256``): a run killed between two renames leaves a
  secondary that disagrees with it, which :func:`check_manifest` refuses, and a
  primary older than its inputs, which make remakes;
* a failure to write (full disk, read-only folder, a path blocked by a folder)
  is one :class:`UserError` naming the file, with every temp file removed and
  the old set untouched; temp files a killed run left are removed by the next
  run that writes those names.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Mapping

from sculpt.core.artefacts import json_bytes, npz_bytes, sha256_file, to_jsonable
from sculpt.core.errors import UserError
from sculpt.core.files import remove_stale_temps, write_temp

#: The field of a manifest (report) that names every other file of its set with its sha256.
MANIFEST_FIELD = "outputs_sha256"
#: The key of the primary artefact in :data:`MANIFEST_FIELD`.
PRIMARY_KEY = "output"

_WHY = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EACCES: "permission denied in its folder",
    errno.EPERM: "permission denied in its folder",
    errno.EROFS: "the file system is read-only",
    errno.EISDIR: "is a folder, expected a file name",
    errno.ENOTDIR: "a part of its folder's path is a file, not a folder",
    errno.EEXIST: "a part of its folder's path is a file, not a folder",
    errno.EFBIG: "the file is too large for the file system",
}


def _why(e: OSError) -> str:
    return _WHY.get(e.errno, e.strerror or e.__class__.__name__)


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def check_output(path, inputs: Mapping[str, object] | None = None) -> Path:
    """Refuse an output path the stage cannot write without harm (a :class:`UserError` naming it).

    ``inputs`` maps each input option (``--patches``) to the path it names (None when not given).
    Refused: the path of an input (it would be overwritten), an existing folder, a path under a
    regular file, a folder the process may not write in.
    """
    path = Path(path)
    for flag, src in (inputs or {}).items():
        if src is not None and _same_file(path, Path(src)):
            raise UserError(f"is also the input {flag}: write the output to another file", file=path)
    if path.is_dir():
        raise UserError("is a folder, expected a file name", file=path)
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise UserError(f"cannot make its folder: {folder} is a file", file=path)
    if os.statvfs(folder).f_flag & os.ST_RDONLY:
        raise UserError(f"cannot write in {folder}: the file system is read-only", file=path)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"cannot write in {folder}: permission denied", file=path)
    return path


@contextmanager
def _folder_locked(folder: Path):
    """Hold an exclusive lock on ``folder`` (another set's renames wait); fsync it when released."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
        os.fsync(fd)
    finally:
        os.close(fd)  # releases the lock


class OutputSet:
    """The files one run of a stage writes, replaced as one set (see the module docstring).

    Parameters
    ----------
    primary : path
        The primary artefact (``-o``), renamed last.
    inputs : mapping
        Input option -> path, for :func:`check_output`.
    beside : names
        Files the set writes in the primary's folder (checked now, like the primary).
    """

    def __init__(self, primary, inputs: Mapping[str, object] | None = None, beside=()):
        self.primary = Path(primary)
        self.inputs = dict(inputs or {})
        self._data: dict[Path, bytes] = {}
        self._manifest: Path | None = None
        self._remove: list[Path] = []
        reserved = [self.primary] + [self.beside(n) for n in beside]
        for p in reserved:
            check_output(p, self.inputs)
            remove_stale_temps(p)
        for p in reserved[1:]:
            if _same_file(p, self.primary):
                raise UserError(f"is the name of a file this stage writes beside its output ({p.name}): "
                                "choose another name", file=self.primary)

    def beside(self, name: str) -> Path:
        """A file in the primary's folder."""
        return self.primary.parent / name

    def add(self, path, data: bytes) -> Path:
        """Add a member with its bytes (nothing is written before :meth:`commit`)."""
        if self._manifest is not None:
            raise RuntimeError("the manifest is the last member added to an output set")
        path = check_output(path, self.inputs)
        if any(_same_file(path, p) for p in self._data):
            raise UserError(f"is the name of two files of this stage's output ({path.name}): choose another name",
                            file=self.primary)
        self._data[path] = data
        return path

    def npz(self, path, meta: Mapping, arrays: Mapping) -> Path:
        """Add an NPZ artefact (validated against its schema now)."""
        return self.add(path, npz_bytes(path, meta, arrays))

    def json(self, path, doc: Mapping) -> Path:
        """Add a JSON artefact (validated against its schema now)."""
        return self.add(path, json_bytes(path, doc))

    def text(self, path, text: str) -> Path:
        """Add a text file (UTF-8)."""
        return self.add(path, text.encode("utf-8"))

    def manifest(self, path, doc: Mapping) -> Path:
        """Add the report that names every other member with its sha256; the last member added.

        The primary is named ``output`` (so that a report does not depend on the name ``-o``
        gives), the others by their path relative to the report.
        """
        path = Path(path)
        others = {(PRIMARY_KEY if p == self.primary else os.path.relpath(p, path.parent)): hashlib.sha256(d).hexdigest()
                  for p, d in self._data.items() if not _same_file(p, path)}
        doc = to_jsonable(doc)
        if others:
            doc[MANIFEST_FIELD] = dict(sorted(others.items()))
        path = self.add(path, json_bytes(path, doc))
        self._manifest = path
        return path

    def remove(self, path) -> None:
        """A file of an earlier run of the stage that this set replaces by nothing (deleted at commit)."""
        self._remove.append(Path(path))

    def commit(self) -> None:
        """Write every member to a temp file, then rename them all (secondaries, manifest, primary)."""
        if self.primary not in self._data:
            raise RuntimeError(f"the primary {self.primary} was never added to its output set")
        last = [p for p in (self._manifest, self.primary) if p is not None]
        order = [p for p in self._data if p not in last] + list(dict.fromkeys(last))
        for p in order + self._remove:
            remove_stale_temps(p)
        temps: dict[Path, Path] = {}
        current, renaming = self.primary, False
        try:
            for current in order:
                temps[current] = write_temp(current, self._data[current])
            with _folder_locked(self.primary.parent):
                renaming = True
                for current in order:
                    os.replace(temps[current], current)
                    del temps[current]
                for current in self._remove:
                    current.unlink(missing_ok=True)
        except OSError as e:
            state = ("the set is partly replaced: run the stage again" if renaming
                     else "the earlier files are untouched")
            raise UserError(f"cannot write: {_why(e)}; {state}", file=current) from None
        finally:
            for tmp in temps.values():
                tmp.unlink(missing_ok=True)


def check_manifest(path, doc: Mapping, primary) -> None:
    """Refuse a report whose set is mixed: a file it names (``primary``: the artefact it reports on)
    differs from the one written with it."""
    path = Path(path)
    for name, sha in sorted((doc.get(MANIFEST_FIELD) or {}).items()):
        other = Path(primary) if name == PRIMARY_KEY else path.parent / name
        if not other.is_file() or sha256_file(other) != sha:
            raise UserError(f"{other} is not the file this report was written with (an interrupted run or "
                            "another writer?): run the stage again", file=path, field=f"{MANIFEST_FIELD}.{name}")


def manifest_matches(path, doc: Mapping, primary) -> bool:
    """Whether :func:`check_manifest` accepts the report."""
    try:
        check_manifest(path, doc, primary)
    except UserError:
        return False
    return True

"""Messages on stderr: progress of long stages by default, more with -v.

Levels: -1 quiet (errors only), 0 default (progress of long stages),
1 verbose (``info``), 2 debug. The command line sets the level once.
"""

from __future__ import annotations

import sys
import time

_level = 0
_t0 = time.perf_counter()


def set_level(level: int) -> None:
    global _level, _t0
    _level = int(level)
    _t0 = time.perf_counter()


def level() -> int:
    return _level


def _emit(msg: str) -> None:
    print(f"[{time.perf_counter() - _t0:7.2f}s] {msg}", file=sys.stderr, flush=True)


def progress(msg: str) -> None:
    """Progress of a long stage (iterations, patches): shown unless -q."""
    if _level >= 0:
        _emit(msg)


def info(msg: str) -> None:
    """Details a user asked for with -v."""
    if _level >= 1:
        _emit(msg)


def debug(msg: str) -> None:
    if _level >= 2:
        _emit(msg)


def warn(msg: str) -> None:
    """Something the user should act on (low coverage, a binding limit): always shown."""
    print(f"warning: {msg}", file=sys.stderr, flush=True)

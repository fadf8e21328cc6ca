"""Messages on stderr: progress of long stages by default, more with -v.

Levels: -1 quiet (errors only), 0 default (progress of long stages),
1 verbose (``info``), 2 debug. The command line sets the level once.

A long task (a patch's solve) shows one live line (:class:`Progress`): on a terminal a bar
redrawn in place; elsewhere (a log file, make's output piped) a line now and then, at
intervals that grow with the task, so that a long stage's log stays short.
"""

from __future__ import annotations

import shutil
import sys
import time

_level = 0
_t0 = time.perf_counter()
_live = None     # the Progress whose bar is on the terminal's last line, if any

#: the live line is redrawn at most this often (s) on a terminal
REDRAW_INTERVAL_S = 0.2
#: off a terminal, the first progress line of a task after this long (s); each next one after
#: twice the wait before, up to PROGRESS_LINE_MAX_S: a task of duration t prints about log2(t) lines
PROGRESS_LINE_FIRST_S = 30.0
PROGRESS_LINE_MAX_S = 300.0
#: characters of the bar itself
BAR_WIDTH = 24


def set_level(level: int) -> None:
    global _level, _t0
    _level = int(level)
    _t0 = time.perf_counter()


def level() -> int:
    return _level


def _clear_live() -> None:
    """A message goes on its own line: the live bar is cleared first (and redrawn by its next update)."""
    if _live is not None:
        _live.close()


def _emit(msg: str) -> None:
    _clear_live()
    print(f"[{time.perf_counter() - _t0:7.2f}s] {msg}", file=sys.stderr, flush=True)


def progress(msg: str) -> None:
    """Progress of a long stage (patches): shown unless -q."""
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
    _clear_live()
    print(f"warning: {msg}", file=sys.stderr, flush=True)


def _duration(s: float) -> str:
    return f"{s:.0f}s" if s < 100 else f"{s / 60:.1f}min"


class Progress:
    """One live progress line of a long task of about ``total`` steps (e.g. the iteration caps of a
    patch's Newton runs; :meth:`extend` when more runs join).

    Shown at the default level only: with -v every step has its own line (``info``) and the
    live line would interleave with them; -q shows nothing. ``stream`` (default stderr) decides
    by ``isatty()`` between the redrawn bar and the occasional line."""

    def __init__(self, label: str, total: int, stream=None):
        self.label, self.total, self.done = label, max(int(total), 0), 0
        self.stream = sys.stderr if stream is None else stream
        self.shown = _level == 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._drawn, self._wait, self._next = 0.0, PROGRESS_LINE_FIRST_S, self.t0 + PROGRESS_LINE_FIRST_S
        self._width = 0
        self.stage, self.text = "", ""
        self._reserved = 0

    def expect(self, steps: int) -> None:
        """``steps`` more steps planned (the parts of the task known ahead), counted in the total now."""
        self.total += max(int(steps), 0)
        self._reserved += max(int(steps), 0)

    def extend(self, steps: int, stage: str = "") -> None:
        """A part of the task of ``steps`` steps (named ``stage``) starts: taken from the steps
        planned by :meth:`expect`, the total grows by what they do not cover."""
        steps = max(int(steps), 0)
        taken = min(steps, self._reserved)
        self._reserved -= taken
        self.total += steps - taken
        self.stage, self.text = stage, ""

    def _line(self, now: float) -> str:
        frac = min(self.done / self.total, 1.0) if self.total else 0.0
        elapsed = now - self.t0
        left = elapsed * (self.total - self.done) / self.done if self.done else 0.0
        bar = "#" * int(round(frac * BAR_WIDTH))
        eta = f", ~{_duration(left)} left" if self.done and self.done < self.total else ""
        what = " ".join(x for x in (self.stage, self.text) if x)
        # the time first: a line cut to the terminal's width keeps it
        return f"{self.label} [{bar:<{BAR_WIDTH}}] {self.done}/{self.total}, {_duration(elapsed)}{eta}: {what}"

    def update(self, steps: int = 1, text: str | None = None) -> None:
        """``steps`` more done; ``text``: what the line says of the current state (e.g. the energy)."""
        self.done += steps
        if text is not None:
            self.text = text
        if not self.shown:
            return
        now = time.perf_counter()
        if self.tty:
            if now - self._drawn >= REDRAW_INTERVAL_S:
                self._draw(self._line(now))
                self._drawn = now
        elif now >= self._next:
            _emit(self._line(now))
            self._wait = min(2.0 * self._wait, PROGRESS_LINE_MAX_S)
            self._next = now + self._wait

    def _draw(self, line: str) -> None:
        global _live
        _live = self
        # a line wider than the terminal wraps, and the carriage return then redraws only its tail
        line = line[:max(shutil.get_terminal_size().columns - 1, 1)]
        pad = " " * max(self._width - len(line), 0)
        self.stream.write("\r" + line + pad)
        self.stream.flush()
        self._width = len(line)

    def close(self) -> None:
        """Clear the live line (the caller prints the task's summary)."""
        global _live
        if _live is self:
            _live = None
        if self.shown and self.tty and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0

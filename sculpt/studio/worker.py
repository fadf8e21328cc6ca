"""One background thread for the studio's heavy steps, so the web server's event loop never waits.

Jobs run one at a time in the order given; a job submitted under a key
replaces the one of that key still waiting (a burst of edits decomposes
once, on the last of them). A job's exception goes to its ``on_error``.
"""

from __future__ import annotations

import threading
import traceback
from collections import OrderedDict
from typing import Callable


class Worker:
    """A single thread running the latest job of every key, in submission order."""

    def __init__(self, name: str = "studio-worker"):
        self._pending: OrderedDict[str, tuple] = OrderedDict()
        self._cv = threading.Condition()
        self._stopped = False
        self._busy = False
        self.running: str | None = None      #: key of the job running now
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, key: str, fn: Callable[[], object], on_done: Callable[[object], None] | None = None,
               on_error: Callable[[BaseException], None] | None = None) -> None:
        with self._cv:
            self._pending.pop(key, None)
            self._pending[key] = (fn, on_done, on_error)
            self._cv.notify_all()

    def idle(self, timeout: float | None = None) -> bool:
        """Wait until no job runs or waits; False on timeout."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._pending and not self._busy, timeout)

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._pending.clear()
            self._cv.notify_all()
        self._thread.join(timeout=5.0)

    def _loop(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._pending or self._stopped)
                if self._stopped:
                    return
                key, (fn, on_done, on_error) = self._pending.popitem(last=False)
                self._busy, self.running = True, key
            try:
                try:
                    out = fn()
                except Exception as e:    # every step's failure is shown, never kills the thread
                    if on_error is None:
                        traceback.print_exc()
                    else:
                        on_error(e)
                else:
                    if on_done is not None:
                        on_done(out)
            except Exception:             # a failing callback must not stop later jobs either
                traceback.print_exc()
            finally:
                with self._cv:
                    self._busy, self.running = False, None
                    self._cv.notify_all()

"""Benchmark helpers: time and peak memory of one call, measured in a forked child.

Each ``bench/bench_<name>.py`` defines ``main()`` that builds its inputs, calls
:func:`measure` on the work to time, and writes ``bench/results/<name>.json``
with :func:`write_result`. ``make bench`` (``python -m bench.run``) runs them all.
"""

from __future__ import annotations

import json
import os
import pickle
import platform
import resource
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def measure(fn, *args, repeat: int = 1, **kwargs) -> dict:
    """Run ``fn(*args, **kwargs)`` in a forked child ``repeat`` times.

    Returns ``{"seconds": best wall time, "seconds_all": [...], "peak_rss_mib":
    the child's peak resident memory, "value": fn's return value (picklable)}``.
    The peak includes what the parent had allocated before the fork.
    """
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        os.close(r)
        try:
            times, value = [], None
            for _ in range(repeat):
                t0 = time.perf_counter()
                value = fn(*args, **kwargs)
                times.append(time.perf_counter() - t0)
            payload = pickle.dumps({"ok": True, "times": times, "value": value})
        except BaseException as e:  # report, never hang the parent
            payload = pickle.dumps({"ok": False, "error": f"{e.__class__.__name__}: {e}"})
        with os.fdopen(w, "wb") as f:
            f.write(payload)
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    _, _, usage = os.wait4(pid, 0)
    out = pickle.loads(data)
    if not out["ok"]:
        raise RuntimeError(out["error"])
    return {"seconds": min(out["times"]), "seconds_all": out["times"],
            "peak_rss_mib": usage.ru_maxrss / 1024.0, "value": out["value"]}


#: the packages whose speed the figures depend on, recorded beside them
PACKAGES = ("numpy", "scipy", "numba", "pin", "coal", "toppra", "trimesh")


def _cpu() -> dict:
    """The processor's model name and clock (MHz) as /proc/cpuinfo gives them (empty elsewhere)."""
    out = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key, value = key.strip(), value.strip()
            if key == "model name" and "cpu_model" not in out:
                out["cpu_model"] = value
            elif key == "cpu MHz" and "cpu_mhz" not in out:
                out["cpu_mhz"] = round(float(value))
    except (OSError, ValueError):
        pass
    return out


def machine() -> dict:
    """What the figures were measured on: the same code ran 4x faster on one session's machine
    and packages than on another's, so both are recorded."""
    from importlib import metadata
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            **_cpu(), "packages": versions}


def write_result(name: str, doc: dict) -> Path:
    """Write ``bench/results/<name>.json`` (sorted keys) and print a one-line summary."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    doc = {"benchmark": name, "machine": machine(), **doc}
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(doc, indent=2, sort_keys=True, default=float) + "\n")
    print(f"{name}: wrote {path}", file=sys.stderr)
    return path

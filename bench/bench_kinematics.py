"""kinematics: ``Cell.forward`` (joint placements and world joint Jacobian) per configuration.

The UR5 + turntable cell (``examples/head/cell.json``), q uniform in [-pi, pi]^7, batches of
T = 1, 100 and 5000 configurations, with and without the Jacobian. Each timing is the median of
7 runs of enough calls to last ~10 ms (in a forked child, :func:`bench._harness.measure`); the
figure is microseconds per configuration. ``pinocchio`` is one ``computeJointJacobians`` /
``forwardKinematics`` per configuration (``Cell.forward_pinocchio``); ``max_abs_diff`` compares
the kernel with it on 5000 configurations (the batched numpy code the kernel replaced is the
reference of tests/test_robot_model.py).

Measured 2026-12-18 on the shared 2 cores at load 2.7-3.5 (three runs, noisy), us per
configuration, kernel / numpy: T = 1: 7-13 / 1000-3400 with the Jacobian, 7-9 / 400-640 without
(the kernel's figure there is the Python call: argument checks, allocation, dispatch);
T = 100: 0.6-1.2 / 15-45 and 0.5-0.9 / 8-17; T = 5000: 0.6-1.0 / 6.4-11.5 and 0.5-0.8 / 4.6-8.1.
The kernel equals the numpy code bit for bit here, Pinocchio to 6e-16.
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

import numpy as np

from bench._harness import measure, write_result
from sculpt.core.config import load_cell
from sculpt.robot import Cell

ROOT = Path(__file__).resolve().parent.parent


def per_config_us(fn, q, jacobians):
    """Median over 7 runs of enough calls of fn(q, jacobians) to last ~10 ms, in us per configuration."""
    t0 = time.perf_counter()
    fn(q, jacobians=jacobians)
    calls = max(1, int(0.01 / (time.perf_counter() - t0)))

    def run():
        for _ in range(calls):
            fn(q, jacobians=jacobians)

    res = measure(run, repeat=7)
    return 1e6 * statistics.median(res["seconds_all"]) / calls / max(len(q), 1)


def main():
    load_start = os.getloadavg()[0]
    cell = Cell.from_config(load_cell(ROOT / "examples" / "head" / "cell.json"))
    rng = np.random.default_rng(0)
    cell.forward(rng.uniform(-np.pi, np.pi, (2, cell.nq)))          # load the compiled kernel
    impls = {"kernel": cell.forward, "pinocchio": cell.forward_pinocchio}
    timings = {}
    for T in (1, 100, 5000):
        q = rng.uniform(-np.pi, np.pi, (T, cell.nq))
        for jac in (True, False):
            key = f"T{T}_{'jacobians' if jac else 'placements'}"
            timings[key] = {}
            for name, fn in impls.items():
                timings[key][f"{name}_us_per_config"] = per_config_us(fn, q, jac)
            t = timings[key]
            print(f"T={T:5d} {'J   ' if jac else 'oMi '}: kernel {t['kernel_us_per_config']:8.3f} us, "
                  f"pinocchio {t['pinocchio_us_per_config']:8.3f} us "
                  f"per configuration", flush=True)
    q = rng.uniform(-2 * np.pi, 2 * np.pi, (5000, cell.nq))
    kin, pin = cell.forward(q), cell.forward_pinocchio(q)
    doc = {
        "load_average_1min": os.getloadavg()[0], "load_average_1min_start": load_start, "nq": cell.nq,
        "us_per_config": timings,
        "max_abs_diff": {"pinocchio_oMi": float(np.abs(kin.oMi - pin.oMi).max()),
                         "pinocchio_J": float(np.abs(kin.J - pin.J).max())},
    }
    write_result("kinematics", doc)


if __name__ == "__main__":
    main()

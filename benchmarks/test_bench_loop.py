"""Compute-cost benchmarks of the closed loop and of ``bench run`` end to end.

Run with ``pytest benchmarks --benchmark-only``; the figures are machine-dependent, so they are
printed and compared between saved runs, never asserted in the unit tests.
"""

from __future__ import annotations

import subprocess
import sys

from bench.core.harness import simulate
from controllers import make_controller
from plants import make_plant


def test_lqr_closed_loop_1000_steps(benchmark):
    plant = make_plant("second_order")
    controller = make_controller("lqr", plant)
    traj = benchmark(simulate, plant, controller, 1000)
    assert traj.x.shape == (1000, 2) and abs(traj.y[-1, 0]) < 1e-6  # it ran and regulated
    if benchmark.stats is not None:  # None under --benchmark-disable
        print(f"\n1000 LQR closed-loop steps: median {benchmark.stats.stats.median * 1e3:.1f} ms")


def test_bench_run_end_to_end(benchmark, tmp_path):
    """``bench run --plant first_order --controllers td3,lqr,mpc`` in a new process, imports included."""
    counter = iter(range(1000))

    def run_once() -> subprocess.CompletedProcess[str]:
        out = tmp_path / f"run{next(counter)}"
        cmd = [
            sys.executable,
            "-m",
            "bench.cli",
            "run",
            "--plant",
            "first_order",
            "--controllers",
            "td3,lqr,mpc",
            "--out",
            str(out),
            "--no-progress",
        ]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120)

    proc = benchmark.pedantic(run_once, rounds=3, iterations=1)
    assert proc.returncode == 0, proc.stderr
    if benchmark.stats is not None:
        print(f"\nbench run end to end: median {benchmark.stats.stats.median:.2f} s")

"""Wall time of ``bench robust`` end to end, the figure of issue 9 (target: <= 60 s on 2 cores).

``bench robust --plant first_order --controllers td3,pid,place,lqr,mpc --scenario combined
--episodes 100`` in a new process, imports, the nominal counterparts, writing and the reports
included; once with the default two worker processes and once with one, so the saving of the
parallel loops is on record beside the total. Run with
``pytest benchmarks/test_bench_robust.py --benchmark-only -s``; the figures are machine-dependent and
printed, never asserted (``.ci/run`` runs it once, with ``--benchmark-disable``, on 3 episodes).
"""

from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest

COMMAND = [
    "robust",
    "--plant",
    "first_order",
    "--controllers",
    "td3,pid,place,lqr,mpc",
    "--scenario",
    "combined",
    "--no-progress",
]
EPISODES = 100


@pytest.mark.parametrize("workers", [2, 1])
def test_bench_robust_100_episodes(benchmark, tmp_path, workers):
    episodes = EPISODES if benchmark.enabled else 3  # --benchmark-disable: a smoke run only
    counter = iter(range(1000))

    def run_once() -> subprocess.CompletedProcess[str]:
        out = tmp_path / f"robust{next(counter)}"
        args = [*COMMAND, "--episodes", str(episodes), "--workers", str(workers), "--out", str(out)]
        return subprocess.run(
            [sys.executable, "-m", "bench.cli", *args], capture_output=True, text=True, timeout=600
        )

    proc = benchmark.pedantic(run_once, rounds=1, iterations=1)  # one round: 20 s or so each
    assert proc.returncode == 0, proc.stderr
    metrics = pd.read_csv(tmp_path / "robust0" / "metrics.csv")
    assert len(metrics) == 2 * 5 * episodes  # every controller on every episode and its counterpart
    if benchmark.stats is not None:
        seconds = benchmark.stats.stats.median
        print(f"\nbench robust, 5 controllers x {episodes} episodes, {workers} worker(s): {seconds:.1f} s")

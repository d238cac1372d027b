"""The benchmark, by job: :mod:`bench.core` (the closed-loop harness, metrics, specification,
statistics, runner, configuration), :mod:`bench.workflows` (robustness runs, training and sweeps, the
paper's reproduction, regression checks), :mod:`bench.tune` (every controller tuned to a
specification) and :mod:`bench.cli` (the ``bench`` command line). Each imports only those before it
in the order cli <- tune <- workflows <- core (import-linter contracts in ``pyproject.toml``)."""

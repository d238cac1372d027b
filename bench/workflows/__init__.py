"""The workflows built on the core: robustness runs, training and sweeps, the paper's reproduction,
regression checks and recomputed summaries. Imports ``bench.core`` (and the packages below it), never
the command line."""

"""The benchmark: closed-loop harness, metrics, configuration, runner and the ``bench`` command line."""

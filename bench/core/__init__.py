"""The evaluation core: the closed-loop harness (the only place saturation is applied), the metrics,
the specification, statistics, episodes and grids, the runner, the configuration and provenance.
Imports ``common``, ``plants``, ``scenarios``, ``controllers`` and ``reports.schema``; nothing else
of ``bench``."""

"""The policies shipped in ``models/``, evaluated under the paper's test conditions.

Each preset is run through the same harness and metrics as every controller, for the preset's test
horizon (its episode length), and compared with the paper's published figure at the tolerance the
project promises.
"""

from __future__ import annotations

import pytest

from bench.config import resolve
from bench.runner import run
from controllers.td3.presets import get_preset

# preset: (relative tolerance on Tr, SSE ceiling in % of the step)
CASES = {
    "table1-1": (0.20, 1.0),
    "table1-3": (0.20, 1.0),
    "table2-2": (0.30, get_preset("table2-2").published["SSE"] + 1.0),
    "table2-4": (0.30, get_preset("table2-4").published["SSE"] + 1.0),
}


def _evaluate(name: str):
    preset = get_preset(name)
    return run(resolve(preset.plant, "td3", preset=name)).metrics.iloc[0]


@pytest.mark.parametrize("name", list(CASES))
def test_linear_plant_policies_match_the_papers_rise_time_and_error(name):
    tolerance, sse_max = CASES[name]
    m = _evaluate(name)
    assert m.Tr == pytest.approx(get_preset(name).published["Tr"], rel=tolerance), m.to_dict()
    assert m.SSE <= sse_max, m.to_dict()


def test_pendulum_policy_swings_from_upright_to_hanging_within_the_papers_error():
    m = _evaluate("table3-3")
    assert m.SSE <= get_preset("table3-3").published["SSE"], m.to_dict()  # 14.01 % of pi

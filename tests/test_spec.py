"""The design specification: parsing, the verdict on an episode, and margins that agree with it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from bench.core.harness import simulate
from bench.core.metrics import evaluate
from bench.core.spec import (
    DEFAULT_SPEC,
    METRICS,
    OPERATORS,
    SETTLED,
    Constraint,
    Spec,
    outcome_of,
    parse_spec,
)
from controllers import STATUS_OK, DecayTarget, make_controller
from plants import ConfigError, make_plant
from reports.schema import OUTCOMES

SETTLED_ROW = {
    "plant": "first_order",
    "controller": "lqr",
    "Tr": 0.55,
    "Tr_10_90": 0.5,
    "Ts": 0.95,
    "O": 0.0,
    "SSE": 0.02,
    "CE_abs": 0.31,
    "CE_sq": 0.12,
    "IAE": 0.26,
    "sat_frac": 0.0,
    "notes": "",
}
NAN_RESPONSE = dict.fromkeys(("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE"), math.nan)


def _row(**values: object) -> dict[str, object]:
    return {**SETTLED_ROW, **values}


@pytest.mark.parametrize(
    ("text", "constraints", "canonical"),
    [
        ("SSE<=2", [("SSE", "<=", 2.0)], "SSE<=2"),
        ("Ts<=3,O<=10,SSE<=2", [("Ts", "<=", 3.0), ("O", "<=", 10.0), ("SSE", "<=", 2.0)], None),
        (" Tr < 0.35 , O<2 ", [("Tr", "<", 0.35), ("O", "<", 2.0)], "Tr<0.35,O<2"),
        ("Ts>=0.5,Ts<=3", [("Ts", ">=", 0.5), ("Ts", "<=", 3.0)], None),
        ("sat_frac>0,IAE<=1e-3", [("sat_frac", ">", 0.0), ("IAE", "<=", 0.001)], "sat_frac>0,IAE<=0.001"),
        ("Tr_10_90<=0.4,CE_abs<=2.5,CE_sq<1", None, None),
        ("O<=0", [("O", "<=", 0.0)], None),  # a bound at the edge of the range can hold
        ("Ts>=2,Ts<=2", [("Ts", ">=", 2.0), ("Ts", "<=", 2.0)], None),
    ],
)
def test_valid_specifications_parse_and_read_back(text, constraints, canonical):
    spec = parse_spec(text)
    if constraints is not None:
        assert spec.constraints == tuple(Constraint(*c) for c in constraints)
    assert spec.text == (canonical or text)
    assert parse_spec(spec.text) == spec


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "--spec needs at least one constraint"),
        ("Ts<=3,", "--spec has an empty entry"),
        ("Ts<=3,,O<=1", "--spec has an empty entry"),
        ("Rise<=3", "unknown metric 'Rise' in 'Rise<=3'; valid metrics: " + ", ".join(METRICS)),
        ("ts<=3", "unknown metric 'ts'"),
        ("<=3", "no metric in '<=3'; valid metrics: Tr, Tr_10_90"),
        ("Ts=3", "operator '=' in 'Ts=3'; valid operators: " + ", ".join(OPERATORS)),
        ("Ts==3", "operator '=='"),
        ("Ts=>3", "operator '=>'"),
        ("Ts!=3", "operator '!='"),
        ("Ts3", "no operator in 'Ts3'"),
        ("Rise", "valid metrics: Tr, Tr_10_90, Ts"),
        ("Ts<=abc", "the bound in 'Ts<=abc' must be a finite number, got 'abc'"),
        ("Ts<=", "the bound in 'Ts<=' must be a finite number"),
        ("Ts<=nan", "must be a finite number"),
        ("Ts<=inf", "must be a finite number"),
        ("Ts<=3 s", "must be a finite number"),
        ("O<-1", "O<-1 can never hold: O (%) lies in [0, inf)"),
        ("Ts<0", "Ts<0 can never hold"),
        ("sat_frac>1", "sat_frac>1 can never hold: sat_frac (0–1) lies in [0, 1]"),
        ("Ts<=3,Ts<=3", "lists Ts<=3 more than once"),
        ("Ts<=3,Ts<2", "Ts<=3, Ts<2 bound Ts twice from the same side"),
        ("O>=1,O>2", "bound O twice from the same side"),
        ("Ts>=3,Ts<=2", "Ts>=3 and Ts<=2 cannot both hold"),
        ("Ts>2,Ts<=2", "Ts>2 and Ts<=2 cannot both hold"),
    ],
)
def test_a_malformed_specification_is_refused_with_what_is_valid(text, message):
    with pytest.raises(ConfigError) as err:
        parse_spec(text)
    assert message in str(err.value)


def test_the_key_names_the_option_in_messages():
    with pytest.raises(ConfigError, match=r"^tune\.spec: unknown metric"):
        parse_spec("X<1", key="tune.spec")


def test_the_default_spec_is_sse_within_2_percent():
    spec = parse_spec(DEFAULT_SPEC)
    assert spec.constraints == (Constraint("SSE", "<=", 2.0),)
    assert spec.judge(_row(SSE=2.0)) == (True, "")
    assert spec.judge(_row(SSE=2.01)) == (False, "SSE = 2.01 > 2")
    assert spec.judge(_row(Ts=math.nan, SSE=0.0))[0] is False  # settling is required too


@pytest.mark.parametrize(
    ("op", "below", "equal", "above"),
    [
        ("<=", True, True, False),
        ("<", True, False, False),
        (">=", False, True, True),
        (">", False, False, True),
    ],
)
def test_each_operator_judges_values_around_its_bound(op, below, equal, above):
    spec = parse_spec(f"O{op}5")
    for value, expected in ((4.0, below), (5.0, equal), (6.0, above)):
        ok, why = spec.judge(_row(O=value))
        assert ok is expected
        assert why == ("" if expected else f"O = {value:g} {_negation(op)} 5")


def _negation(op: str) -> str:
    return {"<=": ">", "<": ">=", ">=": "<", ">": "<="}[op]


def test_every_violated_constraint_is_named():
    spec = parse_spec("Ts<=0.5,O<=10,SSE<=0.01")
    assert spec.judge(_row()) == (False, "Ts = 0.95 > 0.5; SSE = 0.02 > 0.01")


def test_a_constraint_on_an_undefined_metric_fails():
    spec = parse_spec("Tr<=1")
    ok, why = spec.judge(_row(Tr=math.nan, notes="something"))
    assert ok is False and why == "Tr undefined (NaN), needs Tr<=1"


def test_an_unsettled_episode_fails_with_the_metrics_note():
    note = "not settled: leaves the 2% band in the last 10% of the horizon"
    assert parse_spec("SSE<=5").judge(_row(Ts=math.nan, notes=note)) == (False, note)
    ok, why = parse_spec("SSE<=5").judge(_row(Ts=math.nan, notes="never rises: the output ends no closer"))
    assert ok is False and why.startswith("not settled: Ts undefined (never rises")


def test_a_stopped_episode_fails_whatever_its_remaining_metrics_say():
    stop = "diverged at t = 0.4 s (step 4 of 10): |x| = 3 exceeded the divergence limit 2"
    row = _row(**NAN_RESPONSE, notes=f"{stop}; response metrics undefined", sat_frac=0.1)
    spec = parse_spec("sat_frac<=0.5")  # holds, but the episode diverged
    assert spec.judge(row) == (False, f"diverged: {stop}")
    assert spec.margins(row)[SETTLED] == math.inf


@pytest.mark.parametrize(
    "note",
    [
        "step |y_r - y0| = 0.003 is below the minimum step size 0.05: step metrics undefined",
        "zero step: the output starts on the reference",
    ],
)
def test_a_step_too_small_to_measure_is_not_judged(note):
    row = _row(**dict.fromkeys(("Tr", "Tr_10_90", "Ts", "O", "SSE"), math.nan), notes=note)
    ok, why = parse_spec("SSE<=2").judge(row)
    assert ok is None and why == f"not judged: {note}"


# The closed loops below are real: the notes come from the harness and bench.core.metrics, not from this file.


class _Constant:
    def __init__(self, u: float, bad_at: int | None = None) -> None:
        self.name, self.status, self.u, self.bad_at, self.k = "constant", STATUS_OK, u, bad_at, 0

    def reset(self) -> None:
        self.k = 0

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        self.k += 1
        return np.array([math.nan if self.k - 1 == self.bad_at else self.u])


def _judged(traj, spec: str = DEFAULT_SPEC, **kwargs: float) -> tuple[bool | None, str]:
    return parse_spec(spec).judge(dataclasses.asdict(evaluate(traj, "p", **kwargs)))


def test_verdicts_on_real_episodes():
    plant = make_plant("first_order")
    lqr = make_controller("lqr", plant, spec=DecayTarget(K=4.0))
    assert _judged(simulate(plant, lqr, 200)) == (True, "")
    ok, why = _judged(simulate(plant, lqr, 200), "Tr<=0.01")
    assert ok is False and why.startswith("Tr = ") and why.endswith(" > 0.01")
    # place at dt = 10 s diverges (test_harness derives the sample at which it stops)
    coarse = plant.replace(dt=10.0)
    place = make_controller("place", coarse, spec=DecayTarget(K=4.0))
    ok, why = _judged(simulate(coarse, place, 30))
    assert ok is False and why.startswith("diverged: diverged at t = 50 s (step 5 of 30)")
    ok, why = _judged(simulate(plant, _Constant(0.5, bad_at=3), 10))
    assert ok is False and why.startswith("stopped: controller returned the non-finite command [nan]")
    # first_order goes from x0 = 1 to y_ref = 0: a step of 1, below a minimum of 2
    ok, why = _judged(simulate(plant, lqr, 200), min_step=2.0)
    assert ok is None and "below the minimum step size 2" in why


def test_every_outcome_comes_from_a_real_episode_and_rows_without_the_column_read_the_same():
    """The harness and the metrics say how an episode ended (the ``outcome`` column); a row written
    before the column (no ``outcome``) is read from its notes to the same outcome and verdict."""
    plant = make_plant("first_order")
    lqr = make_controller("lqr", plant, spec=DecayTarget(K=4.0))
    coarse = plant.replace(dt=10.0)
    place = make_controller("place", coarse, spec=DecayTarget(K=4.0))
    episodes = {
        "completed": (simulate(plant, lqr, 200), {}),
        "not-settled": (simulate(plant, lqr, 5), {}),  # 0.25 s: still on its way
        "below-min-step": (simulate(plant, lqr, 200), {"min_step": 2.0}),
        "diverged": (simulate(coarse, place, 30), {}),
        "non-finite": (simulate(plant, _Constant(0.5, bad_at=3), 10), {}),
    }
    assert tuple(episodes) == OUTCOMES
    spec = parse_spec(DEFAULT_SPEC)
    for outcome, (traj, kwargs) in episodes.items():
        row = dataclasses.asdict(evaluate(traj, "p", **kwargs))
        assert row["outcome"] == outcome == outcome_of(row)
        legacy = {k: v for k, v in row.items() if k != "outcome"}
        assert outcome_of(legacy) == outcome and spec.judge(legacy) == spec.judge(row)
        assert spec.margins(legacy) == spec.margins(row)


def test_the_outcome_column_decides_not_the_notes():
    row = _row(notes="free text that says nothing of a stop")
    assert parse_spec("SSE<=5").judge(row | {"outcome": "diverged"}) == (
        False,
        "diverged: free text that says nothing of a stop",
    )
    assert parse_spec("SSE<=5").judge(row | {"outcome": "below-min-step"})[0] is None
    assert parse_spec("SSE<=5").judge(row | {"outcome": "completed"}) == (True, "")
    with pytest.raises(
        ConfigError, match="unknown outcome 'exploded' in a metric row; valid: completed, not-settled"
    ):
        parse_spec("SSE<=5").judge(row | {"outcome": "exploded"})


@pytest.mark.parametrize("op", OPERATORS)
def test_margins_are_at_most_zero_exactly_when_the_constraint_holds(op):
    c = Constraint("O", op, 5.0)
    for value in (0.0, 4.0, 5.0 - 1e-12, 5.0, 5.0 + 1e-12, 6.0, 100.0):
        assert (c.margin(value) <= 0) == c.holds(value), value
    assert c.margin(math.nan) == math.inf and not c.holds(math.nan)


def test_margins_are_scaled_by_the_bound_and_signed_by_the_side():
    spec = parse_spec("SSE<=2,Tr>=0.5,O<=0")
    margins = spec.margins(_row(SSE=3.0, Tr=0.4, O=0.25))
    assert margins == {
        SETTLED: 0.0,
        "SSE<=2": pytest.approx(0.5),  # (3 - 2) / 2
        "Tr>=0.5": pytest.approx(0.2),  # (0.5 - 0.4) / 0.5
        "O<=0": pytest.approx(0.25),  # a bound of 0: unscaled
    }
    assert spec.margins(_row(SSE=1.0, Tr=1.0, O=0.0)) == {
        SETTLED: 0.0,
        "SSE<=2": pytest.approx(-0.5),
        "Tr>=0.5": pytest.approx(-1.0),
        "O<=0": 0.0,
    }
    assert spec.margins(_row(SSE=math.nan))["SSE<=2"] == math.inf
    assert spec.margins(_row(Ts=math.nan))[SETTLED] == math.inf


def test_all_margins_within_zero_is_the_same_as_success():
    spec = parse_spec("Ts<=1,O<5,SSE<=0.5")
    rng = np.random.default_rng(0)
    rows = [
        _row(Ts=ts, O=o, SSE=sse)
        for ts, o, sse in zip(
            rng.choice([0.5, 1.0, 1.5, math.nan], 200),
            rng.choice([0.0, 5.0, 6.0], 200),
            rng.choice([0.1, 0.5, 0.9], 200),
            strict=True,
        )
    ]
    assert {spec.judge(r)[0] for r in rows} == {True, False}
    for r in rows:
        assert (max(spec.margins(r).values()) <= 0) == spec.judge(r)[0]


def test_judge_table_stores_verdicts_as_metrics_csv_does():
    frame = pd.DataFrame(
        [
            _row(),
            _row(SSE=3.0),
            _row(Ts=math.nan, SSE=math.nan, notes="zero step: the output starts on the reference"),
        ],
        index=[7, 8, 9],
    )
    table = parse_spec("SSE<=2").judge_table(frame)
    assert list(table.index) == [7, 8, 9]
    np.testing.assert_array_equal(table["success"], [1.0, 0.0, math.nan])
    assert list(table["failure"]) == [
        "",
        "SSE = 3 > 2",
        "not judged: zero step: the output starts on the reference",
    ]


def test_a_row_without_a_bounded_metric_is_a_clear_error():
    with pytest.raises(ConfigError, match="no column 'IAE'"):
        parse_spec("IAE<=1").judge({k: v for k, v in SETTLED_ROW.items() if k != "IAE"})


def test_spec_to_dict_records_the_text_and_constraints():
    data = parse_spec("Ts<=3,O<10").to_dict()
    assert data["text"] == "Ts<=3,O<10"
    assert data["constraints"] == [
        {"metric": "Ts", "op": "<=", "bound": 3.0},
        {"metric": "O", "op": "<", "bound": 10.0},
    ]
    assert Spec(tuple(Constraint(**c) for c in data["constraints"])) == parse_spec(data["text"])


def test_a_time_of_whole_samples_meets_a_bound_it_equals_up_to_rounding():
    tr = 7 * 0.05  # 0.35000000000000003: how a rise in seven samples of 0.05 s comes out
    assert tr > 0.35
    upper, strict = parse_spec("Tr<=0.35").constraints[0], parse_spec("Tr<0.35").constraints[0]
    assert upper.holds(tr) and upper.margin(tr) == 0
    assert not strict.holds(tr) and strict.margin(tr) > 0  # equal to the bound: not below it
    assert not upper.holds(0.35 + 1e-6) and upper.margin(0.35 + 1e-6) > 0  # a real miss stays one

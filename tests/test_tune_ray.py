"""``bench tune --executor ray``: a tiny real tune on one Ray worker gives the local tune's trials;
with two batches in flight it resumes without rerunning finished trials and gives each candidate the
bits of its batch trained here; a plant registered only in this file trains on the workers; a failed
or interrupted batch leaves its candidates to be asked again. One Ray session of 2 CPUs for the
module (its start-up is about 10 s here)."""

from __future__ import annotations

import json
import sys

import pandas as pd
import pytest

import bench.tune.run
from bench.cli import main
from bench.tune import BEST_FILE, TRIALS_FILE, TUNE_FILE, tune
from controllers.td3.store import ModelStore
from controllers.td3.store_keys import parse_label

ray = pytest.importorskip("ray")

SPEC = "Tr<=2,O<=5,SSE<=20"
TINY = {"steps_per_candidate": 1000, "overrides": ["learning_starts=500"]}
"""As tests/test_tune.py: 500 random steps, then 500 gradient steps per candidate."""


@pytest.fixture(scope="module")
def ray_up():
    """One local Ray instance for the module; the tunes use it as they find it (and leave it open)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _tune(tmp, name, budget, plant="first_order", finish=False, **kw):
    """A tiny tune into ``tmp/name``, without its finishing steps (best-run/, the report: 8 s here,
    done by the driver from the study, whichever executor ran the batches; tests/test_tune.py tests
    them) unless ``finish``."""
    args = {"spec": SPEC, "batch": 2, "out": tmp / name, "store": tmp / f"{name}-store", **TINY} | kw
    with pytest.MonkeyPatch.context() as patch:
        if not finish:
            patch.setattr(bench.tune.run, "finish", lambda *a: None)
        return tune(plant, budget=budget, **args)


@pytest.fixture(scope="module")
def both(ray_up, tmp_path_factory):
    """The same tiny tune (one batch of 2) here and on Ray with one worker."""
    tmp = tmp_path_factory.mktemp("tune_ray")
    local = _tune(tmp, "local", 2)
    remote = _tune(tmp, "ray", 2, executor="ray", workers=1)
    return tmp, local, remote


def test_one_worker_gives_the_trials_of_the_local_tune(both):
    tmp, local, remote = both
    assert local.new == remote.new == 2
    here, there = (pd.read_csv(tmp / name / TRIALS_FILE) for name in ("local", "ray"))
    # one batch at a time: each is asked from the same history, so the same candidates, trained to the
    # same bits, told in the same order (the same labels)
    pd.testing.assert_frame_equal(there, here, check_exact=True)
    assert set(there["state"]) == {"COMPLETE"}
    for name in (TUNE_FILE, BEST_FILE):
        assert (tmp / "ray" / name).is_file()
    best = json.loads((tmp / "ray" / BEST_FILE).read_text())
    stored = ModelStore(tmp / "ray-store").verify(parse_label("first_order", best["label"]))
    assert stored["agent_hash"] == best["agent_hash"]
    # the executor is not part of the tune's identity
    assert (tmp / "ray" / TUNE_FILE).read_text() == (tmp / "local" / TUNE_FILE).read_text()


def test_two_batches_in_flight_resume_the_tune_and_give_each_candidate_its_local_bits(both):
    from bench.tune import resolve_tune
    from bench.tune.loop import train_and_evaluate
    from controllers.td3.agent import from_dict

    tmp, _, _ = both
    before = pd.read_csv(tmp / "ray" / TRIALS_FILE)
    assert _tune(tmp, "ray", 6, executor="ray", workers=2).new == 4
    after = pd.read_csv(tmp / "ray" / TRIALS_FILE)
    pd.testing.assert_frame_equal(after.iloc[:2], before)  # finished trials are not run again
    assert after["number"].tolist() == list(range(6)) and set(after["state"]) == {"COMPLETE"}
    # the batches (2, 3) and (4, 5), asked together, trained again here as one population each
    plan = resolve_tune(
        "first_order", SPEC, budget=6, batch=2, out=tmp / "ray", store=tmp / "ray-store", **TINY
    )
    trials = {t.number: t for t in _trials(tmp / "ray")}
    for numbers in ((2, 3), (4, 5)):
        configs = [from_dict(trials[n].user_attrs["agent"]) for n in numbers]
        batch = train_and_evaluate(plan, configs)
        for n, agent, result in zip(numbers, batch.agents, batch.results, strict=True):
            assert agent.config_hash == trials[n].user_attrs["agent_hash"]
            assert result.margins == trials[n].user_attrs["margins"]
            recorded = trials[n].user_attrs["metrics"]
            # the same bits: JSON keeps every float exactly (NaN and infinity as words)
            assert json.dumps({k: result.metrics[k] for k in recorded}) == json.dumps(recorded)


def test_a_tune_of_two_seeds_on_ray_gives_the_local_trials_and_counts_every_agents_steps(
    ray_up, tmp_path, monkeypatch
):
    from bench.tune import loop

    counted = {"on_steps": 0, "batch_done": 0}  # the local trainer's callbacks, a Ray batch's return

    def counting(name):
        real = getattr(loop.TuneBar, name)

        def method(bar, n):
            counted[name] += n
            real(bar, n)

        return method

    for name in counted:
        monkeypatch.setattr(loop.TuneBar, name, counting(name))
    _tune(tmp_path, "local", 2, seeds=2)
    _tune(tmp_path, "ray", 2, seeds=2, executor="ray", workers=1)
    assert counted == {"on_steps": 2 * 2 * 1000, "batch_done": 2 * 2 * 1000}  # candidates x seeds x steps
    here, there = (pd.read_csv(tmp_path / name / TRIALS_FILE) for name in ("local", "ray"))
    pd.testing.assert_frame_equal(there, here, check_exact=True)
    assert {"seeds_met", "met_seed0", "met_seed1", "CE_abs_seed1"} <= set(there)


def test_a_plant_registered_only_here_is_trained_on_the_workers(ray_up, tmp_path, leaky_tank):
    result = _tune(tmp_path, "tank", 2, plant=leaky_tank("ray_tank"), executor="ray", workers=1)
    assert result.new == 2 and set(result.trials["state"]) == {"COMPLETE"}
    assert result.trials["agent_hash"].nunique() == 2


def _trials(out):
    import optuna

    from bench.tune.storage import storage_url
    from bench.tune.study import STUDY_NAME

    study = optuna.load_study(study_name=STUDY_NAME, storage=storage_url(None, out))
    return study.trials


def test_a_failed_batch_cancels_the_other_and_leaves_every_candidate_to_ask_again(
    ray_up, tmp_path, leaky_tank
):
    import numpy as np

    def rhs(x, u, p, ops):
        # Raises where a population's states are stepped (the driver's set-up, which steps one state,
        # works), so every batch fails where it trains, on a worker; nested, so it goes by value.
        if np.ndim(x[0]) > 0:
            raise RuntimeError("the tank's pump failed")
        return [-p["c"] * x[0] + u[0]]

    plant = leaky_tank("failing_tank", rhs=rhs)
    with pytest.raises(RuntimeError, match="pump failed"):
        _tune(tmp_path, "broken", 22, plant=plant, batch=11, executor="ray", workers=2)
    trials = _trials(tmp_path / "broken")
    failed = [t for t in trials if t.state.name == "FAIL"]
    waiting = [t for t in trials if t.state.name == "WAITING"]
    assert len(failed) == 22 and len(trials) == 44
    assert sorted(map(str, (t.params for t in failed))) == sorted(
        map(str, (t.system_attrs.get("fixed_params") for t in waiting))
    )


def test_an_interrupt_cancels_the_batches_in_flight_and_asks_them_again(ray_up, tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ray, "wait", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _tune(tmp_path, "stopped", 4, executor="ray", workers=2)
    trials = _trials(tmp_path / "stopped")
    assert [t.state.name for t in trials] == ["FAIL"] * 4 + ["WAITING"] * 4
    assert [t.params for t in trials[:4]] == [t.system_attrs["fixed_params"] for t in trials[4:]]


def test_a_ray_tune_stopped_in_its_second_batch_keeps_the_outputs_of_its_first(ray_up, tmp_path, monkeypatch):
    import bench.tune.ray_batches
    from common.signals import Terminated

    real, calls = bench.tune.ray_batches.tell_batch, []

    def stopped_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise Terminated("signal SIGTERM")  # what SIGTERM raises in bench (common.signals)
        return real(*args, **kwargs)

    monkeypatch.setattr(bench.tune.ray_batches, "tell_batch", stopped_second)
    with pytest.raises(Terminated):
        _tune(tmp_path, "stopped", 4, executor="ray", workers=1)
    out = tmp_path / "stopped"
    trials = pd.read_csv(out / TRIALS_FILE)
    assert trials["number"].tolist() == [0, 1] and set(trials["state"]) == {"COMPLETE"}
    best = json.loads((out / BEST_FILE).read_text())
    assert best["candidates"] == 2 and best["trial"] in (0, 1)
    stored = ModelStore(tmp_path / "stopped-store").verify(parse_label("first_order", best["label"]))
    assert stored["agent_hash"] == best["agent_hash"]
    assert [t.state.name for t in _trials(out)][:4] == ["COMPLETE"] * 2 + ["FAIL"] * 2


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--executor", "slurm"], "valid: local, ray"),
        (["--threads", "0"], "--threads must be an integer in [1, 256], got 0"),
        (["--executor", "ray", "--threads", "0"], "--threads must be an integer in [1, 256], got 0"),
        (
            ["--executor", "ray", "--address", "not an address"],
            "--address must be a Ray cluster address, HOST:PORT or ray://HOST:PORT",
        ),
        (["--executor", "ray", "--address", "ray://head"], "--address must be a Ray cluster address"),
        (["--executor", "ray", "--address", "head:70000"], "the port of --address head:70000 must be"),
        (["--address", "ray://head:10001"], "with --executor ray"),
        (["--executor", "ray", "--workers", "0"], "--workers must be an integer in"),
        (["--workers", "2"], "with --executor ray"),
        (["--executor", "ray", "no ray"], "needs Ray: pip install -c constraints.txt -e '.[ray]'"),
    ],
)
def test_bad_executor_input_exits_2_before_anything_is_written(tmp_path, capsys, monkeypatch, argv, message):
    if argv[-1] == "no ray":
        monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` finds where Ray is not installed
        argv = argv[:-1]
    out = tmp_path / "out"
    command = ["tune", "--plant", "first_order", "--spec", SPEC, "--out", str(out), "--no-progress", *argv]
    assert main(command) == 2
    assert message in capsys.readouterr().err and not out.exists()


def _closed_port() -> int:
    """A port of this machine where nothing listens (bound, then released)."""
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def test_an_address_where_no_cluster_answers_exits_2_at_once_naming_it(tmp_path):
    """A real ``bench tune --executor ray --address A`` (a process of its own, so that no Ray session
    of this module is connected) where nothing listens at ``A``: exit 2 within 30 s (the bound is
    behaviour, not speed: the probe waits at most bench.core.executors.CONNECT_TIMEOUT, where Ray retried
    for minutes) with one line naming the address, and no output folder."""
    import os
    import subprocess
    import time
    from pathlib import Path

    address = f"127.0.0.1:{_closed_port()}"
    out = tmp_path / "out"
    command = [sys.executable, "-m", "bench.cli", "tune", "--plant", "first_order", "--spec", SPEC]
    command += ["--budget", "2", "--batch", "2", "--steps", "1000", "--set", "learning_starts=500"]
    command += ["--executor", "ray", "--address", address, "--workers", "1"]
    command += ["--out", str(out), "--store", str(tmp_path / "store"), "--no-progress"]
    root = str(Path(__file__).parents[1])
    env = os.environ | {"PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    start = time.monotonic()
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)
    seconds = time.monotonic() - start
    assert done.returncode == 2, done.stderr
    assert seconds < 30
    assert done.stderr.count("\n") == 1
    assert f"cannot reach the Ray cluster at --address {address}" in done.stderr
    assert not out.exists() and not (tmp_path / "store").exists()


@pytest.mark.parametrize("listening", [False, True], ids=["nothing-listens", "ray-init-fails"])
def test_a_ray_session_that_cannot_connect_is_one_error_naming_the_address(monkeypatch, listening):
    """:func:`bench.core.executors.ray_session` (bench sweep's and bench tune's) on a Ray Client address:
    refused before ``ray.init`` where nothing listens; where ``ray.init`` fails (here as it does
    without ``ray[client]``), its ``ValueError`` becomes a ConfigError naming the address; either way
    the caller's SIGTERM handler is left in force. (This module's Ray session is hidden from it.)"""
    import re
    import signal
    import socket

    from bench.core.executors import ray_session
    from common.errors import ConfigError

    def init(**kwargs):
        assert listening, "ray.init called for an address where nothing listens"
        raise ValueError("Ray Client requires pip package `ray[client]`.\nIf you installed ...")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", init)
    monkeypatch.setattr(ray, "shutdown", lambda: None)
    handler = signal.getsignal(signal.SIGTERM)
    with socket.socket() as server:
        if listening:
            server.bind(("127.0.0.1", 0))
            server.listen()
            port = server.getsockname()[1]
        else:
            port = _closed_port()
        address = f"ray://127.0.0.1:{port}"
        reason = "Ray Client requires pip package `ray[client]`." if listening else "Connection refused"
        with pytest.raises(ConfigError, match=re.escape(f"the Ray cluster at --address {address}: {reason}")):
            with ray_session(address, 1):
                pass
    assert signal.getsignal(signal.SIGTERM) is handler


@pytest.mark.slow
def test_sigterm_during_a_ray_tune_cancels_its_batches_and_exits_as_sigterm(tmp_path):
    """A real ``bench tune --executor ray`` (its own Ray instance) sent SIGTERM while its batches train
    (about 60 s here): it ends by SIGTERM, every asked candidate enqueued again, Ray shut down."""
    import signal
    import subprocess
    import time

    out = tmp_path / "out"
    command = [sys.executable, "-m", "bench.cli", "tune", "--plant", "first_order", "--spec", SPEC]
    command += ["--budget", "4", "--batch", "2", "--steps", "50000", "--executor", "ray", "--workers", "2"]
    command += ["--out", str(out), "--store", str(tmp_path / "store"), "--no-progress"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        time.sleep(1)
        if (out / "study.db").is_file() and sum(t.state.name == "RUNNING" for t in _trials(out)) == 4:
            break  # both batches asked, so Ray is up and the tasks are sent
    time.sleep(3)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == -signal.SIGTERM, err  # the console script ends by the signal it got
    assert "interrupted (SIGTERM)" in err
    trials = _trials(out)
    assert [t.state.name for t in trials] == ["FAIL"] * 4 + ["WAITING"] * 4
    assert [t.params for t in trials[:4]] == [t.system_attrs["fixed_params"] for t in trials[4:]]

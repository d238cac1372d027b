"""The population TD3 trainer: batched networks and updates against independent computations, seeded
reproducibility, export to the model store, and a short training against the SB3 reference."""

from __future__ import annotations

import dataclasses
import statistics

import numpy as np
import pandas as pd
import pytest
import torch
from stable_baselines3.common.logger import Logger

from controllers.td3.agent import from_preset
from controllers.td3.batched import MLPStack, Workspace, backward, forward
from controllers.td3.population import TRAINER, train_population
from controllers.td3.population_td3 import PopulationTD3, ReplayLayout
from controllers.td3.presets import get_preset
from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from controllers.td3.shards import split
from controllers.td3.store import ModelStore
from controllers.td3.store_keys import ModelKey
from controllers.td3.train import build_model, make_env, train
from plants import ConfigError, make_plant
from scenarios.library import load_scenario

HYPER = TD3Hyperparameters()


def _sequential(n_in: int, n_out: int) -> torch.nn.Sequential:
    layers: list[torch.nn.Module] = []
    for i, o in zip((n_in, *HYPER.hidden), (*HYPER.hidden, n_out), strict=True):
        layers += [torch.nn.Linear(i, o), torch.nn.ReLU()]
    return torch.nn.Sequential(*layers[:-1])  # no ReLU after the output layer


@pytest.mark.parametrize("n_out", [1, 2])  # one output takes a special path in the batched code
def test_batched_mlp_forward_and_backward_equal_separate_sequentials(n_out):
    torch.manual_seed(0)
    n_in, count, samples = 7, 3, 11
    nets = [_sequential(n_in, n_out) for _ in range(count)]
    stack, grads = (
        MLPStack(count, (n_in, *HYPER.hidden, n_out)),
        MLPStack(count, (n_in, *HYPER.hidden, n_out)),
    )
    for g, net in enumerate(nets):
        stack.set_linear(g, [m for m in net if isinstance(m, torch.nn.Linear)])
    x, upstream = torch.randn(count, samples, n_in), torch.randn(count, samples, n_out)
    ws = Workspace(count, samples, stack.sizes)
    with torch.no_grad():
        out = forward(stack.layers, x, ws).clone()
        grad_x = torch.empty(count, samples, 2)
        backward(stack.layers, x, ws, upstream, grads.layers, slice(3, 5), grad_x)
    for g, net in enumerate(nets):
        xg = x[g].clone().requires_grad_(True)
        y = net(xg)
        torch.testing.assert_close(out[g], y, rtol=1e-6, atol=1e-6)
        (y * upstream[g]).sum().backward()
        expected = [(m.weight.grad, m.bias.grad) for m in net if isinstance(m, torch.nn.Linear)]
        for (w, b), (ew, eb) in zip(grads.linear_state(g), expected, strict=True):
            torch.testing.assert_close(w, ew, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(b, eb, rtol=1e-5, atol=1e-6)
        assert xg.grad is not None
        torch.testing.assert_close(grad_x[g], xg.grad[:, 3:5], rtol=1e-5, atol=1e-6)


def _config(plant, preset, observation: str = "paper"):
    return dataclasses.replace(from_preset(plant, preset), observation=observation)


def _filled_pair(monkeypatch, agents: int, agent: int, observation: str = "paper"):
    """A learner of ``agents`` agents and the SB3 model of agent ``agent``, with the same weights,
    replay data, minibatch indices and target smoothing noise."""
    plant, preset = make_plant("pendulum"), get_preset("table3-2")
    config = _config(plant, preset, observation)
    models = [build_model(make_env(config), HYPER, seed) for seed in range(agents)]
    sb3, plant_obs = models[agent], make_env(config).observation_space.shape
    sb3.set_logger(Logger(None, []))
    buffer = sb3.replay_buffer
    assert buffer is not None and plant_obs is not None
    layout = ReplayLayout(plant_obs[0], 1)
    learner = PopulationTD3(agents, layout, HYPER, torch.Generator().manual_seed(0))
    for p, model in enumerate(models):
        learner.load_sb3(p, model)
    rng = np.random.default_rng(0)
    data = rng.normal(size=(agents, 300, layout.width)).astype(np.float32)
    data[..., layout.action] = rng.uniform(-1, 1, size=(agents, 300, 1))
    for t in range(300):
        learner.replay.add(torch.from_numpy(data[:, t].copy()))
        d = data[agent, t]
        buffer.add(
            d[None, layout.obs],
            d[None, layout.next_obs],
            d[None, layout.action],
            d[None, layout.reward.start],
            np.array([False]),
            [{}],
        )
    # Noise of std 0.4 so that the clip at 0.5 is exercised; SB3 draws it with Tensor.normal_(0, 0.2).
    raw = torch.randn(agents, HYPER.batch_size, 1, generator=torch.Generator().manual_seed(1)) * 0.4
    index = iter(
        torch.randint(0, 300, (2, agents, HYPER.batch_size), generator=torch.Generator().manual_seed(2))
    )
    pending: list[torch.Tensor] = []

    def ours(generator):
        pending.append(next(index))
        return learner.replay.gather(pending[-1])

    monkeypatch.setattr(learner.replay, "sample", ours)
    monkeypatch.setattr(learner, "_draw_noise", lambda out: out.copy_(raw))
    monkeypatch.setattr(buffer, "sample", lambda n, env=None: buffer._get_samples(pending[-1][agent].numpy()))
    monkeypatch.setattr(
        torch.Tensor, "normal_", lambda self, mean=0.0, std=1.0: self.copy_(raw[agent] * std / 0.2)
    )
    return learner, sb3, plant, preset


def _state(model) -> dict[str, torch.Tensor]:
    return {name: t.detach().clone() for name, t in model.policy.state_dict().items()}


@pytest.mark.parametrize("observation", ["paper", "integral"])  # the integral: one input more
def test_two_updates_equal_sb3s_on_the_same_minibatch_and_noise(monkeypatch, observation):
    agent = 1
    learner, sb3, plant, preset = _filled_pair(monkeypatch, agents=3, agent=agent, observation=observation)
    assert learner.replay.layout.n_obs == 9 + (observation == "integral")  # pendulum: cos, sin, rate
    mirror = build_model(make_env(_config(plant, preset, observation)), HYPER, 99)

    def ours() -> dict[str, torch.Tensor]:
        learner.export_sb3(agent, mirror)
        return _state(mirror)

    before = _state(sb3)
    assert all(torch.equal(before[k], v) for k, v in ours().items())  # SB3's initial weights, bit for bit
    for update in (1, 2):  # the second one also updates the actor and Polyak-averages the targets
        learner.update()
        sb3.train(gradient_steps=1, batch_size=HYPER.batch_size)
        theirs, mine = _state(sb3), ours()
        changed = {k for k in theirs if not torch.equal(theirs[k], before[k])}
        assert len(changed) == (16 if update == 1 else 48)  # critics only, then every network
        for name in theirs:
            torch.testing.assert_close(mine[name], theirs[name], rtol=0, atol=1e-6, msg=name)


def test_exported_agent_round_trips_through_the_store_and_predicts_the_batched_actor(tmp_path, monkeypatch):
    learner, _, plant, preset = _filled_pair(monkeypatch, agents=3, agent=0)
    for _ in range(2):  # critics, then actor and targets
        learner.update()
    agent, model = 2, build_model(make_env(from_preset(plant, preset)), HYPER, 2)
    learner.export_sb3(agent, model)
    # The store checks that a configuration is the key's: stored as a (nominal) 1100-step training.
    store, key = ModelStore(tmp_path), ModelKey(plant.name, preset.name, 2, trainer=TRAINER, steps=1100)
    config = from_preset(plant, preset, seed=2, trainer=TRAINER, total_steps=1100)
    store.save(key, model, {"agent": config.to_dict(), "steps": 1100}, _empty_curve())
    loaded, meta = store.load(key)
    assert meta["trainer"] == TRAINER
    obs = torch.randn(3, 5, learner.layout.n_obs, generator=torch.Generator().manual_seed(3))
    for row in range(5):
        batched = learner.act(obs[:, row]).copy()
        predicted, _ = loaded.predict(obs[agent, row].numpy(), deterministic=True)
        # predict() maps [-1, 1] onto the action bounds, (a + 1) - 1 in float32: apply the same map.
        # Two float paths: the batched actor multiplies with bmm over the stacked agents, SB3 with one
        # addmm, and the kernels sum the hidden layers' products in different orders on different
        # CPUs (one float32 ulp apart on an AMD EPYC, equal on others). Equal within ACTOR_ULPS ulps of
        # the largest action, not bit for bit.
        expected = loaded.policy.unscale_action(batched[agent])
        np.testing.assert_allclose(predicted, expected, rtol=0, atol=ACTOR_ULPS * _ulp(plant.u_high))


ACTOR_ULPS = 16
"""How far two float32 evaluations of one actor by different matrix kernels may lie apart, in ulps of
the action bound: the output of a tanh layer reached through two hidden layers of HYPER.hidden units,
each summed in another order (measured: one ulp)."""


def _ulp(bound) -> float:
    return float(np.spacing(np.float32(np.max(np.abs(bound)))))


def _empty_curve() -> pd.DataFrame:
    return pd.DataFrame(columns=["episode", "steps", "return"])


def _weights(agent) -> list[np.ndarray]:
    return [p.detach().numpy().copy() for p in agent.model.policy.parameters()]


def test_seeded_population_training_is_bit_reproducible_and_groups_by_plant():
    first, pendulum = make_plant("first_order"), make_plant("pendulum")
    specs = [(first, "table1-1", 3), (pendulum, "table3-3", 3), (first, "table1-4", 4)]
    hyper = TD3Hyperparameters(learning_starts=150)
    runs = [train_population(specs, hyper, total_steps=400) for _ in range(2)]
    for a, b in zip(*runs, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))
        assert a.curve.equals(b.curve) and a.config_hash == b.config_hash
    agents = runs[0]
    assert [a.config.preset_name() for a in agents] == ["table1-1", "table3-3", "table1-4"]
    assert agents[2].group == (
        ("first_order", agents[0].config_hash, 3),
        ("first_order", agents[2].config_hash, 4),
    )
    assert agents[2].index == 1 and agents[1].group == (("pendulum", agents[1].config_hash, 3),)
    # The hash is that of the agent's own settings, so a sweep can tell which agents are up to date.
    own = from_preset(pendulum, "table3-3", seed=3, trainer=TRAINER, total_steps=400, hyper=hyper)
    assert agents[1].config == own and agents[1].config_hash == own.hash()
    assert len(agents[1].curve) == 2 and len(agents[0].curve) == 0  # 200-step vs 1000-step episodes
    assert agents[0].model._n_updates == 400 - 150
    assert not np.array_equal(_weights(agents[0])[0], _weights(agents[2])[0])


@pytest.mark.parametrize("agents, workers", [(5, 2), (6, 3)])
def test_sharded_training_gives_the_bits_of_one_process(agents, workers):
    """Shards of 3 + 2 and 2 + 2 + 2 agents, each in a worker process of its own, under load-random
    (per-agent truths and loads), with the integral observation: every weight, curve column (returns,
    drawn loads) and update count equals the single-process training's, bit for bit."""
    plant = make_plant("first_order")
    hyper = TD3Hyperparameters(learning_starts=100)
    scenario = load_scenario("load-random").to_dict()
    configs = []
    for seed in range(agents):
        c = from_preset(plant, "table1-1", seed=seed, trainer=TRAINER, total_steps=500, hyper=hyper)
        episode = dataclasses.replace(c.episode, episode_steps=200)
        configs.append(dataclasses.replace(c, scenario=scenario, observation="integral", episode=episode))
    counted: list[int] = []
    one, sharded = (
        train_population(configs),
        train_population(configs, workers=workers, on_steps=counted.append),
    )
    assert [r.count for r in split(agents, workers)] == ([3, 2] if agents == 5 else [2, 2, 2])
    assert sum(counted) == 500 * agents  # the workers' progress reached the parent
    for a, b in zip(one, sharded, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))
        assert list(a.curve.columns)[-2:] == ["load_time", "load_u"] and a.curve.equals(b.curve)
        assert a.model._n_updates == b.model._n_updates == 400 and a.group == b.group
        assert (a.workers, b.workers) == (1, len(split(agents, workers)))
    assert not np.array_equal(_weights(sharded[0])[0], _weights(sharded[-1])[0])


def test_shards_hold_two_agents_or_more_and_need_one_thread():
    assert [(r.start, r.stop) for r in split(7, 2)] == [(0, 4), (4, 7)]
    assert len(split(3, 2)) == 1 and len(split(1, 8)) == 1 and len(split(96, 2)) == 2
    assert all(r.count >= 2 for n in range(2, 40) for w in range(1, 9) for r in split(n, w))
    plant = make_plant("first_order")
    with pytest.raises(ConfigError, match="threads must be 1, not 2"):
        train_population([(plant, "table1-1", s) for s in range(4)], threads=2, workers=2, total_steps=2000)


def test_invalid_specifications_are_refused():
    plant = make_plant("first_order")
    with pytest.raises(ConfigError, match="is for plant 'pendulum'"):
        train_population([(plant, "table3-1", 0)])
    with pytest.raises(ConfigError, match="seed must be an integer"):
        train_population([(plant, "table1-1", -1)])
    with pytest.raises(ConfigError, match="at least one"):
        train_population([])


def _episode_return(model, plant, preset) -> float:
    """Return of one deterministic episode (the presets used here start from the paper's fixed x0)."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(make_env(from_preset(plant, preset)))
    mean, _ = evaluate_policy(model, env, n_eval_episodes=1, deterministic=True)
    return float(mean)


def test_a_short_population_training_learns_about_as_well_as_sb3():
    """3 agents, 4000 steps (1000 random, then 3000 gradient steps), against one SB3 agent of the same
    budget. Loose, because at this budget the outcome varies a lot with the seed (six SB3 seeds gave
    evaluation returns from -4 to -33, six population agents from -8 to -41): each agent must beat
    its untrained policy by 20 % of its return (the bar of the SB3 trainer's own short test), and the
    population's median return must not be worse than twice the SB3 agent's (returns are < 0)."""
    plant, preset, steps = make_plant("first_order"), get_preset("table1-1"), 4000
    agents = train_population([(plant, preset.name, seed) for seed in range(3)], total_steps=steps)
    reference = train(plant, TrainSettings(preset.name, seed=0, total_steps=steps)).model
    sb3_return = _episode_return(reference, plant, preset)
    returns = []
    for seed, agent in enumerate(agents):
        before = _episode_return(
            build_model(make_env(from_preset(plant, preset)), HYPER, seed), plant, preset
        )
        returns.append(_episode_return(agent.model, plant, preset))
        assert returns[-1] > before + 0.2 * abs(before), (seed, before, returns[-1])
        assert agent.curve["return"].iloc[-1] > agent.curve["return"].iloc[0]
    assert statistics.median(returns) >= 2.0 * sb3_return, (returns, sb3_return)


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["table1-1", "table1-3", "table2-2"])
def test_full_population_training_matches_sb3s_spread_of_tr_and_sse(tmp_path, preset):
    """Full-length training of 5 seeds by each trainer (SB3: about 7 minutes per seed), compared by
    :func:`bench.core.stats.same_spread` per metric (Tr with one sample of slack, SSE with 0.1 point, as
    both are quantised). ``test_shipped_population_agents_lie_within_sb3s_spread`` applies the same
    criterion to the shipped agents of the same presets."""
    from bench.core.config import resolve
    from bench.core.runner import run
    from bench.core.stats import same_spread

    seeds = range(5)
    plant = make_plant(get_preset(preset).plant)
    store = ModelStore(tmp_path)
    for agent, seed in zip(train_population([(plant, preset, s) for s in seeds]), seeds, strict=True):
        store.save(
            ModelKey(plant.name, preset, seed, trainer=TRAINER), agent.model, _meta(agent), agent.curve
        )
    for seed in seeds:
        reference = train(plant, TrainSettings(preset, seed=seed))
        store.save(ModelKey(plant.name, preset, seed), reference.model, _meta(reference), reference.curve)

    def metrics(seed: int, trainer: str) -> tuple[float, float]:
        overrides = [f"td3.store={tmp_path}", f"td3.seed={seed}", f"td3.trainer={trainer}"]
        m = run(resolve(plant.name, "td3", preset=preset, overrides=overrides)).metrics.iloc[0]
        return float(m.Tr), float(m.SSE)

    ours = np.array([metrics(s, TRAINER) for s in seeds])
    theirs = np.array([metrics(s, "sb3") for s in seeds])
    for column, name, slack in ((0, "Tr", plant.dt), (1, "SSE", 0.1)):
        ok, account = same_spread(ours[:, column], theirs[:, column], slack=slack)
        assert ok, (name, account, ours[:, column], theirs[:, column])


@pytest.mark.parametrize("preset", ["table1-1", "table1-3", "table2-2"])
def test_shipped_population_agents_lie_within_sb3s_spread(preset):
    """The shipped agents of both trainers (5 seeds each, ``bench sweep``), evaluated afresh under the
    paper's test condition, meet the criterion of the slow test above."""
    from bench.core.config import resolve
    from bench.core.runner import run
    from bench.core.stats import same_spread

    plant = get_preset(preset).plant

    def metrics(seed: int, trainer: str) -> tuple[float, float]:
        overrides = [f"td3.seed={seed}", f"td3.trainer={trainer}"]
        m = run(resolve(plant, "td3", preset=preset, overrides=overrides)).metrics.iloc[0]
        return float(m.Tr), float(m.SSE)

    ours = np.array([metrics(s, TRAINER) for s in range(5)])
    theirs = np.array([metrics(s, "sb3") for s in range(5)])
    for column, name, slack in ((0, "Tr", 0.05), (1, "SSE", 0.1)):
        ok, account = same_spread(ours[:, column], theirs[:, column], slack=slack)
        assert ok, (name, account, ours[:, column], theirs[:, column])


def _meta(agent) -> dict[str, object]:
    return {"agent_hash": agent.config_hash, "agent": agent.config.to_dict(), "steps": agent.steps}


def test_bench_train_population_stores_every_seed_where_bench_run_finds_it(tmp_path, capsys):
    from bench.cli import main
    from bench.core.metrics import TIMING_COLUMNS

    store = tmp_path / "store"
    args = ["train", "--plant", "first_order", "--preset", "table1-1", "--seed", "0,1", "--steps", "1100"]
    assert main([*args, "--trainer", "population", "--store", str(store), "--no-progress"]) == 0
    assert capsys.readouterr().out.count("stored ") == 2
    for seed in (0, 1):
        meta = ModelStore(store).metadata(ModelKey("first_order", "table1-1", seed, TRAINER, steps=1100))
        assert meta["trainer"] == TRAINER and meta["seed"] == seed and len(meta["group"]) == 2

    def metrics(name: str, *extra: str) -> pd.DataFrame:
        run = ["run", "--plant", "first_order", "--controllers", "td3", "--out", str(tmp_path / name)]
        overrides = ["--set", f"td3.store={store}", "--set", "td3.seed=1", "--set", "td3.steps=1100", *extra]
        assert main([*run, *overrides, "--no-progress"]) == 0
        return pd.read_csv(tmp_path / name / "metrics.csv").drop(columns=list(TIMING_COLUMNS))

    # With no SB3 policy stored, the default trainer ("auto") evaluates the population's.
    pd.testing.assert_frame_equal(metrics("auto"), metrics("explicit", "--set", f"td3.trainer={TRAINER}"))


def test_bench_perf_training_prints_both_rates_and_their_ratio_last(capsys):
    from bench.cli import main

    assert main(["perf", "training", "--population", "2", "--steps", "300", "--rounds", "1"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    sb3 = float(next(x for x in lines if x.startswith("sb3:")).split()[1])
    population = float(next(x for x in lines if x.startswith("population:")).split()[1])
    assert lines[-1].startswith("ratio: ")
    assert float(lines[-1].split()[1]) == pytest.approx(population / sb3, rel=0.01, abs=0.06)


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "--plant", "first_order", "--preset", "table1-1", "--trainer", "dqn"], "unknown trainer"),
        (["train", "--plant", "first_order", "--preset", "table1-1", "--seed", "0,x"], "--seed must be"),
        (["perf", "latency"], "valid: training"),
        (["train", "--plant", "first_order", "--workers", "2"], "needs --trainer population"),
        (
            ["train", "--plant", "first_order", "--trainer", "population", "--workers", "0"],
            "--workers must be",
        ),
        (["perf", "training", "--population", "0"], "--population must be"),
        (["perf", "training", "--threads", "0"], "--threads must be"),
        (["perf", "training", "--steps", "50"], "must exceed learning_starts"),
    ],
)
def test_bad_train_and_perf_input_exits_2(tmp_path, capsys, args, message):
    from bench.cli import main

    assert main([*args, "--no-progress"] if args[0] == "train" else args) == 2
    assert message in capsys.readouterr().err

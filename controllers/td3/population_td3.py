"""The TD3 update of P agents at once: stacked actors and twin critics, per-agent replay buffers.

This is the learning half of :mod:`controllers.td3.population` (which steps the plants). Every
operation is SB3's ``TD3.train`` (``stable_baselines3/td3/td3.py``) applied to all agents of a group
in one batched kernel: sample a minibatch per agent, smooth the target action, take the minimum of
the twin target critics, step the critics' Adam on the sum of both mean squared errors and, every
``policy_delay``-th update, step the actor's Adam on ``-mean Q1(s, pi(s))`` and Polyak-average both
target networks. Fujimoto, van Hoof and Meger, "Addressing Function Approximation Error in
Actor-Critic Methods", ICML 2018.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from controllers.td3.batched import Adam, MLPStack, Workspace, backward, forward, polyak
from controllers.td3.settings import TD3Hyperparameters


@dataclass(frozen=True)
class ReplayLayout:
    """Column layout of one stored transition ``[obs, action, reward, next_obs, next_action]``.

    Each network input is then a contiguous column range of a sampled minibatch (P, N, width): the
    critic reads ``[obs, action]`` (SB3's ``cat([obs, action])``), the actor ``obs``, the target
    critic ``[next_obs, next_action]`` and the target actor ``next_obs``. ``next_action`` is not
    stored: the update writes the smoothed target action there.
    """

    n_obs: int
    """Observation size."""
    n_act: int
    """Action size."""

    @property
    def obs(self) -> slice:
        """Columns of the observation."""
        return slice(0, self.n_obs)

    @property
    def action(self) -> slice:
        """Columns of the (normalised) action taken."""
        return slice(self.n_obs, self.n_obs + self.n_act)

    @property
    def reward(self) -> slice:
        """The reward column (a slice, so that it keeps its axis)."""
        return slice(self.n_obs + self.n_act, self.n_obs + self.n_act + 1)

    @property
    def next_obs(self) -> slice:
        """Columns of the next observation (the terminal one at a timeout)."""
        start = self.n_obs + self.n_act + 1
        return slice(start, start + self.n_obs)

    @property
    def next_action(self) -> slice:
        """Columns the target action is written into."""
        start = 2 * self.n_obs + self.n_act + 1
        return slice(start, start + self.n_act)

    @property
    def width(self) -> int:
        """Floats per transition."""
        return 2 * (self.n_obs + self.n_act) + 1


@dataclass(frozen=True)
class Rows:
    """Agents ``start ... stop - 1`` of a group of ``size``: the shard one learner trains.

    Every random draw of a group is made at the group's size and read at the shard's rows, so that a
    shard's agents see the numbers they would see trained with the whole group (bit for bit: the
    other arithmetic is per agent).
    """

    size: int
    start: int
    stop: int

    @classmethod
    def whole(cls, size: int) -> Rows:
        """All of a group of ``size``."""
        return cls(size, 0, size)

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)

    @property
    def count(self) -> int:
        """Agents in the shard."""
        return self.stop - self.start


class Replay:
    """P circular replay buffers of one capacity in one preallocated float32 tensor.

    All agents of a group add one transition per step, so they share the write position and the fill
    level; each samples its own minibatch, uniformly with replacement over its stored transitions
    (SB3's ``ReplayBuffer.sample``). The indices are drawn for the whole group (``rows``) and read
    at this shard's agents.
    """

    def __init__(
        self, agents: int, capacity: int, batch: int, layout: ReplayLayout, rows: Rows | None = None
    ) -> None:
        self.agents, self.capacity, self.layout = agents, capacity, layout
        self.rows = Rows.whole(agents) if rows is None else rows
        if self.rows.count != agents:
            raise ValueError(f"{agents} buffers cannot hold the {self.rows.count} agents of {self.rows}")
        self.storage = torch.empty(agents * capacity, layout.width)
        self.batch = torch.empty(agents, batch, layout.width)
        self._drawn = torch.empty(self.rows.size, batch, dtype=torch.int64)
        self._index = self._drawn[self.rows.slice]
        self._rows = torch.empty(agents, batch, dtype=torch.int64)
        self._offsets = torch.arange(agents).mul_(capacity).unsqueeze(1)
        self.pos = self.size = 0

    def add(self, rows: Tensor) -> None:
        """Store one transition per agent, ``rows`` (P, width)."""
        self.storage.view(self.agents, self.capacity, -1)[:, self.pos].copy_(rows)
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, generator: torch.Generator) -> Tensor:
        """A fresh minibatch (P, N, width) per agent, written into :attr:`batch`."""
        torch.randint(0, self.size, self._drawn.shape, generator=generator, out=self._drawn)
        return self.gather(self._index)

    def gather(self, index: Tensor) -> Tensor:
        """The transitions at positions ``index`` (P, N) of each agent's buffer, into :attr:`batch`."""
        torch.add(index, self._offsets, out=self._rows)
        torch.index_select(self.storage, 0, self._rows.view(-1), out=self.batch.view(-1, self.layout.width))
        return self.batch


@dataclass
class Networks:
    """The four network stacks of P agents: actors and twin critics, each with its target.

    Critic ``c`` of agent ``p`` is network ``c P + p`` of the critic stacks (G = 2P), so that the
    twin critics of all agents form one batch after their shared first-layer input.
    """

    actor: MLPStack
    actor_target: MLPStack
    critic: MLPStack
    critic_target: MLPStack

    @classmethod
    def zeros(cls, agents: int, layout: ReplayLayout, hidden: tuple[int, ...]) -> Networks:
        """Zero-filled networks of ``agents`` agents (``hidden`` units per hidden layer)."""
        actor = MLPStack(agents, (layout.n_obs, *hidden, layout.n_act))
        critic = MLPStack(2 * agents, (layout.n_obs + layout.n_act, *hidden, 1))
        return cls(actor, actor.like(), critic, critic.like())

    @property
    def agents(self) -> int:
        return self.actor.count

    def stacks(self) -> tuple[MLPStack, MLPStack, MLPStack, MLPStack]:
        return self.actor, self.actor_target, self.critic, self.critic_target

    def rows(self, rows: Rows) -> Networks:
        """A copy of the networks of agents ``rows.start ... rows.stop - 1`` only."""
        out = Networks.zeros(rows.count, *self._shape())
        out.put(0, self, rows.start, rows.count)
        return out

    def put(self, start: int, source: Networks, source_start: int = 0, count: int | None = None) -> None:
        """Copy ``count`` agents (default: all of ``source``) from agent ``source_start`` of
        ``source`` on into agents ``start ...`` of these networks."""
        n = source.agents - source_start if count is None else count
        with torch.no_grad():
            for mine, theirs, copies in zip(self.stacks(), source.stacks(), (1, 1, 2, 2), strict=True):
                for c in range(copies):  # the twin critics: network c P + p
                    to, frm = c * self.agents + start, c * source.agents + source_start
                    for (w, b), (w_from, b_from) in zip(mine.layers, theirs.layers, strict=True):
                        w[to : to + n].copy_(w_from[frm : frm + n])
                        b[to : to + n].copy_(b_from[frm : frm + n])

    def _shape(self) -> tuple[ReplayLayout, tuple[int, ...]]:
        sizes = self.actor.sizes
        return ReplayLayout(sizes[0], sizes[-1]), tuple(sizes[1:-1])

    def load_sb3(self, agent: int, model: Any) -> None:
        """Take agent ``agent``'s networks (actor, critics and targets) from an SB3 TD3 model."""
        with torch.no_grad():
            for stack, index, module in self._pairs(agent, model):
                stack.set_linear(index, _linears(module))

    def export_sb3(self, agent: int, model: Any) -> None:
        """Write agent ``agent``'s networks into an SB3 TD3 model of the same architecture."""
        with torch.no_grad():
            for stack, index, module in self._pairs(agent, model):
                for lin, (w, b) in zip(_linears(module), stack.linear_state(index), strict=True):
                    lin.weight.copy_(w)
                    lin.bias.copy_(b)

    def _pairs(self, agent: int, model: Any) -> list[tuple[MLPStack, int, torch.nn.Module]]:
        P = self.agents
        pairs = [(self.actor, agent, model.actor.mu), (self.actor_target, agent, model.actor_target.mu)]
        for c in range(2):
            pairs.append((self.critic, c * P + agent, model.critic.q_networks[c]))
            pairs.append((self.critic_target, c * P + agent, model.critic_target.q_networks[c]))
        return pairs


class PopulationTD3:
    """Networks, optimisers, replay buffers and the update of P TD3 agents.

    Critic ``c`` of agent ``p`` is network ``c P + p`` of the critic stacks (G = 2P), so that the
    twin critics of all agents form one batch after their shared first-layer input.

    Parameters
    ----------
    agents : int
        P.
    layout : ReplayLayout
        Observation and action sizes.
    hyper : TD3Hyperparameters
    generator : torch.Generator
        Source of the minibatch indices and the target smoothing noise.
    rows : Rows, optional
        Where these P agents lie in their group (default: they are the group): the generator's
        draws are made for the whole group and read at these rows.
    """

    def __init__(
        self,
        agents: int,
        layout: ReplayLayout,
        hyper: TD3Hyperparameters,
        generator: torch.Generator,
        rows: Rows | None = None,
    ) -> None:
        P, N, h = agents, hyper.batch_size, tuple(hyper.hidden)
        self.agents, self.layout, self.hyper, self.generator = P, layout, hyper, generator
        actor_sizes, critic_sizes = (layout.n_obs, *h, layout.n_act), (layout.n_obs + layout.n_act, *h, 1)
        self.networks = Networks.zeros(P, layout, h)
        self.actor, self.critic = self.networks.actor, self.networks.critic
        self.actor_target, self.critic_target = self.networks.actor_target, self.networks.critic_target
        self._actor_grad, self._critic_grad = self.actor.like(), self.critic.like()
        self.actor_optimizer = Adam(self.actor.flat, hyper.actor_lr)
        self.critic_optimizer = Adam(self.critic.flat, hyper.critic_lr)
        self.replay = Replay(P, hyper.buffer_size, N, layout, rows)
        self.rows = self.replay.rows
        self._ws_act = Workspace(P, 1, actor_sizes)
        self._ws_actor, self._ws_critic = Workspace(P, N, actor_sizes), Workspace(2 * P, N, critic_sizes)
        self._action = torch.empty(P, 1, layout.n_act)
        self._tanh = torch.empty(P, N, layout.n_act)
        self._drawn_noise = torch.empty(self.rows.size, N, layout.n_act)
        self._noise = self._drawn_noise[self.rows.slice]
        self._target = torch.empty(P, N, 1)
        self._dq = torch.empty(2 * P, N, 1)
        self._dq_actor = torch.full((P, N, 1), -1.0 / N)  # d(-mean Q1)/dQ1
        self._da = torch.empty(P, N, layout.n_act)
        self._dpre = torch.empty(P, N, layout.n_act)
        self.updates = 0

    def act(self, obs: Tensor) -> Any:
        """Deterministic actions (P, n_act), float32 numpy, for observations ``obs`` (P, n_obs)."""
        out = forward(self.actor.layers, obs.unsqueeze(1), self._ws_act)
        torch.tanh(out, out=self._action)
        return self._action[:, 0].numpy()

    def update(self) -> None:
        """One gradient step of every agent on its own minibatch (SB3's ``TD3.train``, one iteration)."""
        hyper, lay, P = self.hyper, self.layout, self.agents
        batch = self.replay.sample(self.generator)
        critic_in = batch[..., lay.obs.start : lay.action.stop]
        self._critic_target_values(batch)
        q = forward(self.critic.layers, critic_in, self._ws_critic)
        # d/dq of mse(q1, y) + mse(q2, y): the factor autograd's mse_loss backward applies.
        torch.sub(q.view(2, P, -1, 1), self._target, out=self._dq.view(2, P, -1, 1))
        self._dq.mul_(2.0 / q.shape[1])
        backward(self.critic.layers, critic_in, self._ws_critic, self._dq, self._critic_grad.layers)
        self.critic_optimizer.step(self._critic_grad.flat)
        self.updates += 1
        if self.updates % hyper.policy_delay == 0:
            self._actor_step(batch)
            polyak(self.critic_target.flat, self.critic.flat, hyper.tau)
            polyak(self.actor_target.flat, self.actor.flat, hyper.tau)

    def _critic_target_values(self, batch: Tensor) -> None:
        # y = r + gamma min(Q1', Q2')(s', clip(pi'(s') + clip(eps, -c, c), -1, 1)); never terminal:
        # every episode end is a timeout, which SB3 bootstraps.
        hyper, lay, P = self.hyper, self.layout, self.agents
        out = forward(self.actor_target.layers, batch[..., lay.next_obs], self._ws_actor)
        torch.tanh(out, out=self._tanh)
        self._draw_noise(self._drawn_noise)  # the whole group's, read at this shard's rows
        self._noise.clamp_(-hyper.target_noise_clip, hyper.target_noise_clip)
        next_action = batch[..., lay.next_action]
        torch.add(self._tanh, self._noise, out=next_action)
        next_action.clamp_(-1.0, 1.0)
        target_in = batch[..., lay.next_obs.start : lay.next_action.stop]
        q_next = forward(self.critic_target.layers, target_in, self._ws_critic)
        torch.minimum(q_next[:P], q_next[P:], out=self._target)
        self._target.mul_(hyper.gamma).add_(batch[..., lay.reward])

    def _draw_noise(self, out: Tensor) -> None:
        # Target policy smoothing noise, before its clip (a method, so that a test can fix it).
        out.normal_(0.0, self.hyper.target_noise, generator=self.generator)

    def _actor_step(self, batch: Tensor) -> None:
        lay, P = self.layout, self.agents
        obs = batch[..., lay.obs]
        action = batch[..., lay.action]  # the stored actions are spent: hold pi(s) there instead
        torch.tanh(forward(self.actor.layers, obs, self._ws_actor), out=action)
        q1, ws_q1 = self.critic.narrow(0, P), self._ws_critic.narrow(0, P)
        critic_in = batch[..., lay.obs.start : lay.action.stop]
        forward(q1, critic_in, ws_q1)
        backward(q1, critic_in, ws_q1, self._dq_actor, None, lay.action, self._da)
        torch.ops.aten.tanh_backward.grad_input(self._da, action, grad_input=self._dpre)
        backward(self.actor.layers, obs, self._ws_actor, self._dpre, self._actor_grad.layers)
        self.actor_optimizer.step(self._actor_grad.flat)

    # -- SB3 models ------------------------------------------------------------------------------
    def load_sb3(self, agent: int, model: Any) -> None:
        """Take agent ``agent``'s networks (actor, critics and targets) from an SB3 TD3 model."""
        self.networks.load_sb3(agent, model)

    def export_sb3(self, agent: int, model: Any) -> None:
        """Write agent ``agent``'s networks into an SB3 TD3 model of the same architecture."""
        self.networks.export_sb3(agent, model)


def _linears(module: torch.nn.Module) -> list[torch.nn.Linear]:
    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]

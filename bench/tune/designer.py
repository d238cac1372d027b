"""A point of a controller family's search space turned into a judged design, here or in worker
processes.

A :class:`Designer` is what a design tune needs to judge a point, as plain data: the family's name,
the tune's :class:`~bench.tune.judge.Judge` and the specification's K. It rebuilds the family's search
space from them (:meth:`controllers.registry.ControllerEntry.space`), since a space's ``compose`` is
the family's closure and cannot be pickled, so that a worker process builds the same designs as the
tune's own process. :func:`judging` evaluates a batch of points one after another, or spread over a
pool of worker processes (:func:`common.signals.worker_pool`: an interrupt terminates them); either
way the evaluations come back in the order of the points, and are the same.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from bench.tune.judge import Evaluation, Judge
from common.errors import ConfigError
from common.signals import picklable, start_method, worker_pool
from controllers.base import DecayTarget

if TYPE_CHECKING:
    from controllers.search import SearchSpace
    from scenarios.episodes import Episode

WORKERS = 2
"""Worker processes that judge a batch by default, where the machine has the cores: the 2 cores a
tune is sized for (a batch's designs are independent, so two workers halve its judging time)."""
Judging = Callable[[Sequence[Mapping[str, Any]]], list[Evaluation]]
"""``judging(points) -> evaluations``, one per point, in order."""


@dataclass(frozen=True)
class Designer:
    """Designs a family's controller at a point of its search space and judges it (plain data: it is
    pickled to workers)."""

    controller: str
    """The registered controller (a family with a settings search space)."""
    judge: Judge
    K: float
    """The specification the family's space and default design are made for."""

    def space(self) -> SearchSpace:
        """The family's search space on the judge's plant (as :func:`bench.tune.compare.resolve_comparison`
        builds it)."""
        from controllers.registry import get_controller

        space = get_controller(self.controller).space(self.judge.plant, DecayTarget(K=self.K))
        if space is None:
            raise ConfigError(f"controller {self.controller!r} declares no search space")
        return space

    def settings(self, space: SearchSpace, point: Mapping[str, Any]) -> Any:
        """The family's settings at ``point`` of ``space`` (its defaults with the point's overrides)."""
        from controllers.registry import get_controller

        return space.settings(get_controller(self.controller).settings(), point)

    def design(self, space: SearchSpace, point: Mapping[str, Any]) -> Any:
        """The controller of ``point``, designed on the nominal plant.

        Raises
        ------
        ConfigError
            Where the family refuses the point (no design).
        """
        from controllers.registry import make_controller

        return make_controller(
            self.controller, self.judge.plant, self.settings(space, point), DecayTarget(K=self.K)
        )

    def evaluate(
        self, space: SearchSpace, point: Mapping[str, Any], loops: Sequence[Episode] | None = None
    ) -> Evaluation:
        """Design and judge ``point`` (a refusal is an infeasible evaluation with its reason)."""
        try:
            controller = self.design(space, point)
        except ConfigError as exc:
            return self.judge.refused(str(exc))
        return self.judge.judge(controller, loops)


@dataclass(frozen=True)
class _Task:
    """What a worker is sent per point: the designer, the space it must rebuild, and the point."""

    designer: Designer
    space: dict[str, Any]
    """The tune's space as JSON data (:meth:`~controllers.search.SearchSpace.to_dict`), checked
    against the worker's own."""
    point: dict[str, Any]


_BUILT: dict[str, Any] = {}
"""A worker's space and episodes of the designer it was last sent (built once per tune)."""


def _evaluate(task: _Task) -> Evaluation:
    """A worker's evaluation of one point; the space and the episodes are built on its first task."""
    if _BUILT.get("designer") != task.designer:
        space = task.designer.space()
        if space.to_dict() != task.space:
            raise ConfigError(
                f"the search space of {task.designer.controller!r} built in a worker differs from the "
                "tune's: a tune whose space is not the family's own must run with workers=1"
            )
        _BUILT.update(designer=task.designer, space=space, loops=task.designer.judge.loops())
    return task.designer.evaluate(_BUILT["space"], task.point, _BUILT["loops"])


@contextlib.contextmanager
def judging(
    designer: Designer, space: SearchSpace, loops: Sequence[Episode] | None, workers: int
) -> Iterator[Judging]:
    """A function that judges a batch of points of ``space`` on the episodes ``loops`` (a scenario's,
    or ``None``): in this process one after another (``workers`` 1), or on a pool of ``workers``
    processes, open for the block, each of which rebuilds the space and draws the same episodes itself
    (:meth:`~bench.tune.judge.Judge.loops`). The pool's workers are forked where the platform can (no
    start-up imports), else spawned; each point is a task of its own, so that a slow design (a long
    MPC horizon) does not hold back the others. A designer that cannot be pickled (a plant defined by
    a lambda) is judged in this process."""
    if workers <= 1 or not picklable(designer):
        yield lambda points: [designer.evaluate(space, point, loops) for point in points]
        return
    shown = space.to_dict()
    with worker_pool(workers, start_method=start_method()) as pool:
        yield lambda points: pool.map(_evaluate, [_Task(designer, shown, dict(p)) for p in points], 1)


def available_cores() -> int:
    """CPU cores this process may run on (its affinity where the platform tells it)."""
    import os

    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1

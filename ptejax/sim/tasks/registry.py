"""What makes a task that task (`Task`), and the registry that names them: `get(name)`, `names()`, `register`.

A task is static: the env reads it at trace time (EnvConfig.task names it), so its numbers and functions
shape the compiled programs and nothing about it is traced.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Mapping

from ptejax.sim import scene
from ptejax.sim.tasks import rules

BLOCK_FEATURES = 6  # per block in obs["state"]: pos (3), cos 2yaw, sin 2yaw, is_blue
DEMONSTRATORS = ("teleop", "classic")  # the scripted demonstrator's kinds (sim.expert.ExpertConfig.for_task)


def _count(v) -> bool:
    """An int >= 1, not a bool."""
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """One task: its scene blocks, where they start, an episode's length, the contact budget, the demonstrator's
    settings, its success rule and where an unseen object starts in its layout; the estimator reads its state."""

    name: str
    n_blocks: int
    start: Callable  # (key, swapped (), block_order) -> colour (N,), xy (N, 2), yaw (N,): the blocks at reset
    max_seconds: float  # an episode's length when EnvConfig.max_seconds is None
    shapes: tuple[scene.BlockShape, ...] | None = None  # the scene's blocks in index order; None: 2-stud bricks
    geom_pairs: int | None = None  # max_geom_pairs "auto": MJX collides the k nearest pairs (None: all of them)
    contact_points: int | None = None  # max_contact_points "auto": MJX keeps the n deepest (None: the scene's 64)
    expert: Mapping[str, Mapping[str, float]] = dataclasses.field(default_factory=dict)  # demonstrator -> the
    # ExpertConfig fields it sets (a kind left out: ExpertConfig's defaults; "classic" never dwells)
    outcome: Callable = rules.outcome  # (sorted, wrong, dropped, timeout, sim_error) -> (success, done, failure)
    object_xy: Callable | None = None  # (ks, kj, n) -> (n, 2): where unseen objects start (sim.unseen.layouts)

    def __post_init__(self):
        where = f"Task {self.name!r}"
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ValueError(f"Task name={self.name!r}: allowed a non-empty identifier (e.g. 'two')")
        if not (_count(self.n_blocks) and self.n_blocks <= 8):
            raise ValueError(f"{where}: n_blocks={self.n_blocks!r}: allowed an int in 1..8")
        for f in ("start", "outcome"):
            if not callable(getattr(self, f)):
                raise ValueError(f"{where}: {f}={getattr(self, f)!r}: allowed a function")
        if self.object_xy is not None and not callable(self.object_xy):
            raise ValueError(f"{where}: object_xy={self.object_xy!r}: allowed None or a function")
        m = self.max_seconds
        if not (isinstance(m, (int, float)) and not isinstance(m, bool) and math.isfinite(m) and m > 0):
            raise ValueError(f"{where}: max_seconds={m!r}: allowed a finite float > 0")
        s = self.shapes
        if s is not None and not (isinstance(s, tuple) and len(s) == self.n_blocks
                                  and all(isinstance(b, scene.BlockShape) for b in s)):
            raise ValueError(f"{where}: shapes={s!r}: allowed None or a tuple of {self.n_blocks} scene.BlockShape")
        for f in ("geom_pairs", "contact_points"):
            v = getattr(self, f)
            if not (v is None or _count(v)):
                raise ValueError(f"{where}: {f}={v!r}: allowed None (all) or an int >= 1")
        e = self.expert
        if not (isinstance(e, Mapping) and set(e) <= set(DEMONSTRATORS) and all(isinstance(v, Mapping) for v in e.values())):
            raise ValueError(f"{where}: expert={e!r}: allowed a dict from {DEMONSTRATORS} to ExpertConfig fields")

    @property
    def block_shapes(self) -> tuple[scene.BlockShape, ...]:
        """The scene's blocks in index order."""
        return self.shapes or (scene.TWO_STUD,) * self.n_blocks

    @property
    def state_dim(self) -> int:
        """Length of obs["state"], what a state policy and the camera estimator read: the blocks' features, 2 flags."""
        return BLOCK_FEATURES * self.n_blocks + 2


_TASKS: dict[str, Task] = {}


def names() -> list[str]:
    """The registered tasks' names, sorted."""
    return sorted(_TASKS)


def get(name: str) -> Task:
    """The task registered as `name`."""
    if not (isinstance(name, str) and name in _TASKS):
        raise ValueError(f"task={name!r}: allowed {names()}")
    return _TASKS[name]


def register(task: Task) -> Task:
    """Add a task under its name (refused if the name is taken); returns it."""
    if not isinstance(task, Task):
        raise ValueError(f"task={task!r}: allowed a tasks.Task")
    if task.name in _TASKS:
        raise ValueError(f"task name {task.name!r}: already registered; allowed a name not in {names()}")
    _TASKS[task.name] = task
    return task


class BlockCounts(Mapping):
    """name -> n_blocks of every registered task, live (env.TASKS)."""

    def __getitem__(self, name: str) -> int:
        return _TASKS[name].n_blocks  # KeyError, as a dict's: `in` relies on it

    def __iter__(self) -> Iterator[str]:
        return iter(names())

    def __len__(self) -> int:
        return len(_TASKS)

    def __repr__(self) -> str:
        return repr(dict(self))

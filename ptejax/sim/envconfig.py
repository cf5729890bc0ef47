"""The environment's static settings: the reset conditions and EnvConfig (validated, hashable), which names its task."""
from __future__ import annotations

import dataclasses
import numbers

import numpy as np

from ptejax.sim import starts, tasks
from ptejax.sim.control import ControlConfig

TASKS = tasks.BlockCounts()  # name -> blocks of every registered task (ptejax.sim.tasks), live
CONDITIONS = ("basic", "swapped", "lights_off", "both")


def _is_real(v) -> bool:
    """A finite real number, not a bool (True is 1 in Python, never a meaningful setting here)."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and bool(np.isfinite(v))


BLOCK_FEATURES = tasks.BLOCK_FEATURES  # per block in obs["state"]: pos (3), cos 2yaw, sin 2yaw, is_blue


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static environment settings (hashable; static under jit)."""

    task: str = "single"  # a registered task's name (tasks.get, tasks.names)
    ctrl_hz: float = 20.0
    max_seconds: float | None = None  # None: the task's (15 s for single, 75 s for four)
    image_hw: tuple[int, int] | None = None  # per-eye (H, W) of obs["images"]; None: state only
    image_supersample: int = 1  # rays per pixel side, averaged (render.RenderConfig.supersample)
    control: ControlConfig = ControlConfig()
    home_height: float = 0.20  # TCP height of the rest pose (m)
    solver_iterations: int | None = None  # None: the scene's 5 Newton iterations (fewer lose grasps)
    ls_iterations: int | None = None  # None: the scene's 3 line-search steps (converged; 2 lose grasps)
    max_geom_pairs: int | str | None = "auto"  # MJX broadphase: the k nearest pairs; "auto": the task's
    max_contact_points: int | str | None = "auto"  # MJX keeps the n deepest; "auto": the task's, None: 64
    substep_unroll: int = 1  # unroll of the substep scan: the same physics, a different GPU program
    rules: tasks.Rules = tasks.Rules()  # thresholds of the task's rules (held, sorted, placed, ...)
    block_order: str = "visual"  # four blocks numbered as a person would sort them (starts.visual_key), or "random"

    def __post_init__(self):
        tasks.get(self.task)  # a registered name, else one line naming the registered ones
        if not (_is_real(self.ctrl_hz) and 1.0 <= self.ctrl_hz <= 200.0):
            raise ValueError(f"ctrl_hz={self.ctrl_hz!r}: allowed a float in [1, 200]")
        sub = 1.0 / (self.ctrl_hz * 0.005)
        if abs(sub - round(sub)) > 1e-6:
            raise ValueError(f"ctrl_hz={self.ctrl_hz}: 1/ctrl_hz must be a multiple of the 5 ms physics step")
        if self.max_seconds is not None and not (_is_real(self.max_seconds) and self.max_seconds > 0):
            raise ValueError(f"max_seconds={self.max_seconds!r}: allowed None (the task's) or a finite float > 0")
        if not (_is_real(self.home_height) and 0.03 <= self.home_height <= 0.5):
            raise ValueError(f"home_height={self.home_height!r}: allowed a float in [0.03, 0.5] (m)")
        for name in ("solver_iterations", "ls_iterations"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and 1 <= v <= 100):
                raise ValueError(f"{name}={v!r}: allowed None (the scene's) or an int in [1, 100]")
        k = self.max_geom_pairs
        if not (k is None or k == "auto" or (isinstance(k, int) and not isinstance(k, bool) and k >= 1)):
            raise ValueError(f"max_geom_pairs={k!r}: allowed 'auto' (the task's), None (all pairs) or an int >= 1")
        n = self.max_contact_points
        if not (n is None or n == "auto" or (isinstance(n, int) and not isinstance(n, bool) and n >= 1)):
            raise ValueError(f"max_contact_points={n!r}: allowed 'auto' (the task's), None (the scene's 64) "
                             "or an int >= 1")
        if not (isinstance(self.substep_unroll, int) and 1 <= self.substep_unroll <= self.substeps):
            raise ValueError(f"substep_unroll={self.substep_unroll!r}: allowed an int in [1, {self.substeps}]")
        hw = self.image_hw
        if hw is not None and not (isinstance(hw, tuple) and len(hw) == 2 and all(
                isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_)) and v >= 4 for v in hw)):
            raise ValueError(f"image_hw={hw!r}: allowed None (state only) or a tuple (H, W) of ints >= 4")
        s = self.image_supersample
        if not (isinstance(s, numbers.Integral) and not isinstance(s, (bool, np.bool_)) and 1 <= s <= 8):
            raise ValueError(f"image_supersample={s!r}: allowed an int in [1, 8] (rays per pixel side)")
        if self.block_order not in starts.BLOCK_ORDERS:
            raise ValueError(f"block_order={self.block_order!r}: allowed {starts.BLOCK_ORDERS}")
        if not isinstance(self.rules, tasks.Rules):
            raise ValueError(f"rules={self.rules!r}: allowed a tasks.Rules")

    @property
    def n_blocks(self) -> int:
        return tasks.get(self.task).n_blocks

    @property
    def geom_pairs(self) -> int | None:
        """Contact pairs collided per step (None: all)."""
        return tasks.get(self.task).geom_pairs if self.max_geom_pairs == "auto" else self.max_geom_pairs

    @property
    def contact_points(self) -> int | None:
        """Contacts kept per step, the deepest (None: the scene's 64)."""
        return tasks.get(self.task).contact_points if self.max_contact_points == "auto" else self.max_contact_points

    @property
    def ctrl_dt(self) -> float:
        return 1.0 / self.ctrl_hz

    @property
    def substeps(self) -> int:
        return int(round(self.ctrl_dt / 0.005))

    @property
    def max_steps(self) -> int:
        secs = self.max_seconds or tasks.get(self.task).max_seconds
        return int(round(secs * self.ctrl_hz))

    @property
    def state_dim(self) -> int:
        return tasks.get(self.task).state_dim

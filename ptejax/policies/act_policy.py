"""ACT behind the policy interface (ptejax/policies/base.py): a chunk at z = 0 from the (t-1, t) history.

A camera policy composed with an estimator (ACTConfig.state_from_images, saved.compose) is an ACT model too:
it reads every step's estimate as it is, inside the model; ptejax/policies/perceive.py reads it otherwise.
"""
from __future__ import annotations

import dataclasses

from ptejax.policies import act, base


def reads(cfg: act.ACTConfig) -> tuple:
    """The observation keys an ACT model reads: the pose, the privileged state unless estimated, the images."""
    return ("pose",) + ("state",) * cfg.reads_state + ("images",) * cfg.reads_images


@dataclasses.dataclass(frozen=True)
class ACTPolicy:
    """An ACT model of `cfg` (params and norm as saved.load returns them); no state of its own."""

    cfg: act.ACTConfig

    @property
    def reads(self) -> tuple:
        return reads(self.cfg)

    @property
    def chunk(self) -> int:
        return self.cfg.chunk

    @property
    def env_images(self) -> dict:
        """The env.EnvConfig fields that render what it reads (rollout.check_env)."""
        return self.cfg.env_images

    def init_state(self, ecfg):
        return ()

    def infer(self, params, norm, obs: dict, state, *, key):
        """act.infer at z = 0 (the key is not used: inference is deterministic)."""
        return act.infer(params, self.cfg, norm, obs), state


base.register("act", ACTPolicy)

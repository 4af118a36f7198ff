"""IC3Net (Singh et al. 2019): CommNet plus a learned talk/silent gate per agent.

Reference: `baselines/comm.py` with --ic3net (= --commnet --hard_attn) and `baselines/trainer.py`:
- the gate is an extra 2-way action head on the final hidden state (`num_actions += [2]`);
- the gate sampled at step t is used at step t+1 (`info['comm_action'] = action[-1]`); every
  episode starts silent (`comm_action = zeros` at t = 0); here it lives in the carry ("gate");
- a silent agent is masked like a dead one: it neither sends nor receives (see commnet.py);
- its log-prob joins the action log-prob in the loss: returned as `comm_logp`, its entropy as
  `comm_entropy`. Passing `comm_action` re-scores a recorded gate instead of sampling.
- --comm_action_one (used for Traffic Junction) forces the gate open from the second step on.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn

from magic_mj.policies.commnet import CommNetConfig, CommNetNet
from magic_mj.policies.common import ModulePolicy


@dataclasses.dataclass(frozen=True)
class IC3NetConfig(CommNetConfig):
    comm_action_one: bool = False
    """--comm_action_one: the gate used is always 1 (from t = 1); the head still learns."""


@dataclasses.dataclass(frozen=True)
class IC3NetPolicy(ModulePolicy):
    name: str = "ic3net"
    gated = True

    config_type = IC3NetConfig

    @property
    def n_rounds(self) -> int:
        return self.config.comm_passes

    def _module(self) -> nn.Module:
        return CommNetNet(
            self.config, self.action_spec, gated=True, comm_action_one=self.config.comm_action_one
        )

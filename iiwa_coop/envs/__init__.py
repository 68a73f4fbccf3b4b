"""Environments other people's controllers and policies can drive (the ``envs`` extra:
``pip install iiwa-coop[envs]``): :class:`CoopTransportEnv` (Gymnasium, one agent for all
arms, registered as ``iiwa_coop/CoopTransport-v0``) and :class:`CoopTransportParallelEnv`
(PettingZoo's Parallel API, one agent per arm, talking through the scenario's network).
Both step the run's own loop, one control period a step (docs/envs.md)."""

from __future__ import annotations

import gymnasium

from iiwa_coop.envs.episode import RewardTerms
from iiwa_coop.envs.gym_env import CoopTransportEnv, default_reward
from iiwa_coop.envs.parallel_env import CoopTransportParallelEnv, default_rewards

__all__ = [
    "ENV_ID",
    "CoopTransportEnv",
    "CoopTransportParallelEnv",
    "RewardTerms",
    "default_reward",
    "default_rewards",
]

ENV_ID = "iiwa_coop/CoopTransport-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        ENV_ID,
        entry_point="iiwa_coop.envs.gym_env:CoopTransportEnv",
        vector_entry_point="iiwa_coop.envs.vector_env:CoopTransportVectorEnv",
    )

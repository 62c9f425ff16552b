"""Replay-buffer components: the rank-based sampler and the buffer factory."""

from agv_torchrl.data.buffers import (
    REDUCTIONS,
    SAMPLERS,
    GatherTensorStorage,
    PerAgentReplayBuffer,
    make_replay_buffer,
)
from agv_torchrl.data.rank import RankPrioritizedSampler
from agv_torchrl.data.reductions import reduce_per_agent

__all__ = [
    "REDUCTIONS",
    "GatherTensorStorage",
    "PerAgentReplayBuffer",
    "RankPrioritizedSampler",
    "SAMPLERS",
    "make_replay_buffer",
    "reduce_per_agent",
]

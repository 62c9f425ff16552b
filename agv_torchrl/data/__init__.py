"""Replay-buffer components: the rank-based sampler and the buffer factory."""

from agv_torchrl.data.buffers import REDUCTIONS, SAMPLERS, make_replay_buffer
from agv_torchrl.data.rank_sampler import RankPrioritizedSampler

__all__ = ["REDUCTIONS", "RankPrioritizedSampler", "SAMPLERS", "make_replay_buffer"]

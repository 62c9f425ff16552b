"""The AGV world: dynamics, scenario sampling, rewards, the TorchRL env and its Gymnasium face."""

from agv_torchrl.envs.agv_env import INFO_KEYS, AGVEnv
from agv_torchrl.envs.dynamics import PAPER_ACTION_TABLE, paper_action_table
from agv_torchrl.envs.rewards import RewardWeights

__all__ = ["AGVEnv", "INFO_KEYS", "PAPER_ACTION_TABLE", "RewardWeights", "paper_action_table"]

"""agv_torchrl: multi-AGV path planning on TorchRL."""

import gymnasium as _gym

from agv_torchrl.envs import AGVEnv
from agv_torchrl.training import TrainedPolicy, Trainer, load_checkpoint

__version__ = "0.1.0"

if "agv_torchrl/AGV-v0" not in _gym.registry:
    _gym.register(
        id="agv_torchrl/AGV-v0",
        entry_point="agv_torchrl.envs.gym_env:AGVGymEnv",
        vector_entry_point="agv_torchrl.envs.gym_vector:AGVVectorEnv",
    )

__all__ = ["AGVEnv", "TrainedPolicy", "Trainer", "__version__", "load_checkpoint"]

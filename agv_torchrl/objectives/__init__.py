"""The DDPG/MADDPG loss wiring (one code path, a ``centralised`` flag), and its target update."""

from agv_torchrl.objectives.maddpg import ACTOR_UPDATES, MADDPGLoss, add_agent_done
from agv_torchrl.objectives.target import ForeachSoftUpdate

__all__ = ["ACTOR_UPDATES", "ForeachSoftUpdate", "MADDPGLoss", "add_agent_done"]

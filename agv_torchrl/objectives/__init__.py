"""The DDPG/MADDPG loss wiring (one code path, a ``centralised`` flag)."""

from agv_torchrl.objectives.maddpg import ACTOR_UPDATES, MADDPGLoss, add_agent_done

__all__ = ["ACTOR_UPDATES", "MADDPGLoss", "add_agent_done"]

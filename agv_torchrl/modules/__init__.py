"""Actor and critic factories built from TorchRL modules."""

from agv_torchrl.modules.actors import make_actor
from agv_torchrl.modules.critics import make_critic
from agv_torchrl.modules.distributions import GumbelOneHotCategorical

__all__ = ["GumbelOneHotCategorical", "make_actor", "make_critic"]

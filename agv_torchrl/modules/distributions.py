"""A one-hot categorical whose reparametrised sample is a straight-through Gumbel-softmax."""

from __future__ import annotations

import torch
from torchrl.modules.distributions import OneHotCategorical, ReparamGradientStrategy

GRADIENTS = ("gumbel", "pass_through")


def _one_hot(scores: torch.Tensor) -> torch.Tensor:
    """The one-hot of each row's arg-max, in ``scores``' dtype.

    ``F.one_hot(scores.argmax(-1), n).to(scores.dtype)``, with the ones written
    into zeros directly (a quarter of its cost for a ``[1024, 2, 10]`` batch on
    a CPU core: no int64 one-hot to convert).
    """
    index = scores.argmax(-1, keepdim=True)
    return torch.zeros_like(scores).scatter_(-1, index, 1.0)


class GumbelOneHotCategorical(OneHotCategorical):
    """TorchRL's :class:`~torchrl.modules.distributions.OneHotCategorical` with a temperature.

    ``rsample`` returns a hard one-hot sample (what the env accepts) whose gradient
    is that of the relaxed Gumbel-softmax sample at ``temperature`` (the original
    MADDPG's relaxation, made straight-through). ``gradient="pass_through"``
    instead uses TorchRL's pass-through strategy (the softmax's gradient).

    Examples:
        >>> logits = torch.zeros(3, 10, requires_grad=True)
        >>> d = GumbelOneHotCategorical(logits=logits, temperature=0.5)
        >>> a = d.rsample()
        >>> a.sum(-1).tolist(), a.requires_grad
        ([1.0, 1.0, 1.0], True)
    """

    # ProbabilisticActor draws ``rsample()`` (differentiable) only when this is set
    has_rsample = True

    def __init__(
        self,
        logits: torch.Tensor | None = None,
        probs: torch.Tensor | None = None,
        *,
        temperature: float = 1.0,
        gradient: str = "gumbel",
        **kwargs,
    ) -> None:
        if gradient not in GRADIENTS:
            raise ValueError(f"gradient={gradient!r}: expected one of {GRADIENTS}")
        if not temperature > 0:
            raise ValueError(f"temperature={temperature!r}: expected > 0")
        super().__init__(
            logits=logits, probs=probs, grad_method=ReparamGradientStrategy.PassThrough, **kwargs
        )
        self.temperature = temperature
        self.gradient = gradient

    @property
    def mode(self) -> torch.Tensor:
        """The arg-max one-hot, in the logits' float dtype (the env's action dtype)."""
        return _one_hot(self.logits)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode

    def rsample(self, sample_shape: torch.Size | None = None) -> torch.Tensor:
        shape = torch.Size([]) if sample_shape is None else torch.Size(sample_shape)
        logits = self.logits.expand(*shape, *self.logits.shape)
        if self.gradient == "pass_through":
            soft = torch.softmax(logits, dim=-1)
            hard = self.sample(shape).to(soft.dtype)
        else:
            gumbel = -torch.empty_like(logits).exponential_().log()
            soft = torch.softmax((logits + gumbel) / self.temperature, dim=-1)
            hard = _one_hot(soft)
        # (soft - soft.detach()) is exactly zero: the value stays an exact one-hot
        return hard + (soft - soft.detach())

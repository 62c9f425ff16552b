"""The soft target update as one multi-tensor call over every parameter."""

from __future__ import annotations

import torch
from torchrl.objectives import SoftUpdate


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's :class:`~torchrl.objectives.SoftUpdate`, applied with one ``torch._foreach_lerp_``.

    ``SoftUpdate.step`` walks the loss's nested parameter tensordicts and
    lerps each target towards its source, one key lookup and one kernel per
    tensor (about 0.33-0.34 ms per update for the default's two 2x64 networks on one
    CPU thread). This subclass pairs the target and source tensors once, when
    the updater is initialised, and lerps them all in one call: the same
    operation on the same numbers (``target + (1 - eps) (source - target)``),
    so the targets come out bit for bit as ``SoftUpdate``'s (tested), in about
    0.03 ms. The pairing holds because the loss's parameter tensors stay the
    same objects (the optimisers update them in place, ``load_state_dict``
    copies into them, ``.to()`` swaps their data), which is what the
    optimisers already rely on.

    Examples:
        >>> from agv_torchrl.config import Config
        >>> from agv_torchrl.training.builders import make_env, make_learner
        >>> loss = make_learner(Config(), make_env(Config(), num_envs=1, seed=0)).loss
        >>> updater = ForeachSoftUpdate(loss, tau=0.01)
        >>> targets, sources = updater.pairs
        >>> len(targets), len(sources)  # weight and bias of 3 layers, actor and critic
        (12, 12)
    """

    def init_(self) -> None:
        super().init_()
        targets, sources = [], []
        for key, source in self._sources.items(True, True):
            key = key if isinstance(key, tuple) else (key,)
            targets.append(self._targets.get(("target_" + key[0], *key[1:])))
            sources.append(source)
        self.pairs = (targets, sources)

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialised (init_()) before step()")
        for name in self._target_names:  # as SoftUpdate: the loss's lazy target attributes
            getattr(self.loss_module, name)
        targets, sources = self.pairs
        if any(target.requires_grad for target in targets):
            raise RuntimeError("the target parameter is part of a graph.")
        # through .data, as SoftUpdate: no version bump that a graph holding a target would see
        torch._foreach_lerp_([t.data for t in targets], [s.data for s in sources], 1 - self.eps)

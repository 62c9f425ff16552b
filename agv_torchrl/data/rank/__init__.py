"""The rank-based prioritized sampler (the paper's Eq. 17), as a package.

* :mod:`~agv_torchrl.data.rank.sampler`: :class:`RankPrioritizedSampler`, the
  TorchRL ``PrioritizedSampler`` (arguments, storage sync, sampling, state);
* :mod:`~agv_torchrl.data.rank.order`: the rank order of the entries (one
  interface, :class:`~agv_torchrl.data.rank.order.RankOrder`) and its numpy
  implementation; :mod:`~agv_torchrl.data.rank._numba`: its numba twin;
* :mod:`~agv_torchrl.data.rank.law`: the rank law (Zipf normaliser, draws,
  probabilities and weights);
* :mod:`~agv_torchrl.data.rank.keys`: the int64 ordering keys.

``DEFAULT_BACKEND`` and ``HAVE_NUMBA`` are read from this package each time a
sampler is built (or unpickled), so that setting them here takes effect.
"""

from agv_torchrl.data.rank._numba import HAVE_NUMBA
from agv_torchrl.data.rank.sampler import BACKENDS, RankPrioritizedSampler
from agv_torchrl.data.reductions import REDUCTIONS

#: The backend of samplers built with ``backend=None``: ``None`` picks
#: ``"numba"`` when it is available, else ``"numpy"``; set it to force one.
DEFAULT_BACKEND: str | None = None

__all__ = ["BACKENDS", "DEFAULT_BACKEND", "HAVE_NUMBA", "REDUCTIONS", "RankPrioritizedSampler"]

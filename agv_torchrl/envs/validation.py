"""Input checks of the AGV world: constructor arguments and actions.

Each raises a ``ValueError`` that names the value and what is allowed.
"""

from __future__ import annotations

import math

import torch


def check_int(name: str, value, minimum: int) -> None:
    """``value`` must be an ``int`` (not a ``bool``) of at least ``minimum``.

    Examples:
        >>> check_int("n_agents", 0, 1)
        Traceback (most recent call last):
        ...
        ValueError: n_agents=0: expected an integer >= 1
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}={value!r}: expected an integer >= {minimum}")


def check_positive(name: str, value) -> None:
    """``value`` must be a finite number above 0.

    Examples:
        >>> check_positive("dt", float("nan"))
        Traceback (most recent call last):
        ...
        ValueError: dt=nan: expected a finite number > 0
    """
    if not (isinstance(value, (int, float)) and 0.0 < value < math.inf):
        raise ValueError(f"{name}={value!r}: expected a finite number > 0")


def check_continuous_action(
    action: torch.Tensor, shape: tuple[int, int], *, low: torch.Tensor, high: torch.Tensor
) -> None:
    """A ``[*shape, 2]`` float (speed, angular velocity) action within ``[low, high]``.

    Examples:
        >>> low, high = torch.tensor([0.0, -1.0]), torch.tensor([0.5, 1.0])
        >>> check_continuous_action(torch.zeros(3, 2, 2), (3, 2), low=low, high=high)
        >>> check_continuous_action(torch.ones(3, 2, 2), (3, 2), low=low, high=high)
        Traceback (most recent call last):
        ...
        ValueError: action out of range: expected speed in [0, 0.5] and angular velocity in [-1.0, 1.0], got speed in [1, 1] and angular velocity in [1, 1]
    """
    expected = (*shape, 2)
    if tuple(action.shape) != expected or not action.is_floating_point():
        raise ValueError(
            f"action of shape {tuple(action.shape)} and dtype {action.dtype}: expected "
            f"a float tensor of shape {expected} (speed, angular velocity)"
        )
    # one fused test; NaN fails every comparison
    if bool(((action >= low) & (action <= high)).all()):
        return
    finite = torch.isfinite(action)
    if not bool(finite.all()):
        raise ValueError(
            f"action contains NaN or infinite values ({action[~finite][:4].tolist()}): "
            "expected finite floats"
        )
    max_speed, max_angular = float(high[0]), float(high[1])
    raise ValueError(
        f"action out of range: expected speed in [0, {max_speed}] and angular "
        f"velocity in [-{max_angular}, {max_angular}], got "
        f"speed in [{action[..., 0].min():.3g}, {action[..., 0].max():.3g}] and "
        f"angular velocity in [{action[..., 1].min():.3g}, {action[..., 1].max():.3g}]"
    )


def check_categorical_action(action: torch.Tensor, shape: tuple[int, int], n_actions: int) -> None:
    """An integer ``[*shape]`` action with values in ``[0, n_actions)``.

    Examples:
        >>> check_categorical_action(torch.tensor([[0, 9]]), (1, 2), 10)
        >>> check_categorical_action(torch.tensor([[0, 10]]), (1, 2), 10)
        Traceback (most recent call last):
        ...
        ValueError: action index out of range (got values in [0, 10]): expected values in [0, 9]
    """
    if (
        tuple(action.shape) != tuple(shape)
        or action.is_floating_point()
        or action.is_complex()
        or action.dtype == torch.bool
    ):
        raise ValueError(
            f"action of shape {tuple(action.shape)} and dtype {action.dtype}: expected an "
            f"integer tensor of shape {tuple(shape)} with values in [0, {n_actions - 1}]"
        )
    low, high = (int(v) for v in torch.aminmax(action))
    if low < 0 or high >= n_actions:
        raise ValueError(
            f"action index out of range (got values in [{low}, {high}]): expected values "
            f"in [0, {n_actions - 1}]"
        )


def decode_checked_one_hot(
    action: torch.Tensor, shape: tuple[int, int], table_and_ones: torch.Tensor
) -> torch.Tensor:
    """The (speed, angular velocity) ``[*shape, 2]`` of a one-hot action, checked on the way.

    ``table_and_ones`` is the action table ``[A, 2]`` with a column of ones
    appended (``[A, 3]``): one matrix product decodes the action and sums its rows.

    Examples:
        >>> table = torch.tensor([[0.5, 0.0], [0.0, 1.0]])
        >>> both = torch.cat([table, torch.ones(2, 1)], dim=1)
        >>> decode_checked_one_hot(torch.tensor([[[0.0, 1.0]]]), (1, 1), both).tolist()
        [[[0.0, 1.0]]]
        >>> decode_checked_one_hot(torch.tensor([[[0.5, 0.5]]]), (1, 1), both)
        Traceback (most recent call last):
        ...
        ValueError: action is not one-hot: expected exactly one 1 and zeros elsewhere in the last dimension (size 2); NaN or soft probabilities are not accepted
    """
    n_actions = table_and_ones.shape[0]
    if tuple(action.shape) != (*shape, n_actions) or action.is_complex():
        raise ValueError(
            f"action of shape {tuple(action.shape)}: expected a one-hot tensor of shape "
            f"{(*shape, n_actions)}"
        )
    values = action.to(table_and_ones.dtype)
    decoded = values @ table_and_ones  # [B, n, 3]: speed, angular velocity, row sum
    # one-hot: every entry is 0 or 1 (x (x - 1) == 0; NaN fails) and every row sums to 1
    if bool((values * (values - 1)).any() | (decoded[..., 2] != 1).any()):
        raise ValueError(
            "action is not one-hot: expected exactly one 1 and zeros elsewhere in the "
            f"last dimension (size {n_actions}); NaN or soft probabilities are not accepted"
        )
    return decoded[..., :2]

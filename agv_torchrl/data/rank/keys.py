"""Ordering keys: one int64 per entry that sorts by (priority descending, slot ascending).

The high 32 bits hold ``TOP - float32_bits(priority)`` (the bit pattern of a
non-negative float32 is monotone in its value), the low 32 bits the slot.
Sorting keys ascending therefore sorts by priority descending, ties broken by
the smaller slot index, and every key is unique.

The per-slot table of the rank order holds -1 for an empty slot, else the
entry's key, with the sign bit (:data:`RECENT_FLAG`) set while the entry sits
in the recent set (a key never has all of its 63 low bits set, so a flagged key
is never -1).
"""

from __future__ import annotations

import numpy as np

SLOT_BITS = 32
SLOT_MASK = (1 << SLOT_BITS) - 1
TOP = 0x7FFFFFFF
RECENT_FLAG = np.int64(-(2**63))
KEY_MASK = np.int64(2**63 - 1)
#: dtype of positions and counts (capacity < 2**31)
POS = np.int32
#: block size of the fence over the sorted array (a power of two)
FENCE = 16
#: spare entries at the end of each fold buffer: the compiled fold copies runs
#: in blocks of this many entries, writing up to ``FOLD_BLOCK - 1`` past a run
FOLD_BLOCK = 16


def pack(priority: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """The keys of float32 ``priority`` (non-negative, not ``-0.0``) at ``slots``."""
    bits = priority.view(np.int32).astype(np.int64)
    return ((TOP - bits) << SLOT_BITS) | slots


def priorities_of(keys: np.ndarray) -> np.ndarray:
    """The float32 priorities packed in ``keys`` (flag cleared)."""
    bits = (TOP - ((keys & KEY_MASK) >> SLOT_BITS)).astype(np.int32)
    return bits.view(np.float32)


def slots_of(keys: np.ndarray) -> np.ndarray:
    """The slots packed in ``keys``."""
    return keys & SLOT_MASK


def unique_keys(
    idx: np.ndarray, value: np.ndarray, eps: float
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """The update's unique slots (sorted) and the keys of their ``value + eps`` in float32.

    When a slot appears several times its last value wins. Also returns the
    largest kept value and whether every ``value + eps`` fits in float32 (the
    keys of the others are meaningless).
    """
    n = idx.shape[0]
    if n > 1:
        # sort by (index, position): sorted indices make the table lookups
        # cache-friendly, and the last position of each index wins
        comp = idx * n + np.arange(n, dtype=np.int64)
        comp.sort()
        pick = comp % n
        idx = comp // n
        last = np.empty(n, dtype=bool)
        last[-1] = True
        np.not_equal(idx[1:], idx[:-1], out=last[:-1])
        if not last.all():
            idx, pick = idx[last], pick[last]
        value = value[pick]
    vmax = float(value.max())
    stored = (value + eps).astype(np.float32)
    finite = bool(np.isfinite(stored).all())
    stored += np.float32(0.0)  # turns -0.0 into +0.0
    return idx, pack(stored, idx), vmax, finite

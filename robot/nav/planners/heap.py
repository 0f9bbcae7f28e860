"""A binary min-heap over preallocated numpy arrays, for numba search loops.

numba's ``heapq`` on typed lists works, but explicit arrays let a search be paused and resumed
across calls (the state lives in arrays the caller owns) and grow without reflection overhead.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def new_heap(capacity: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(keys, items, size) with ``size`` a 1-element array so numba code can update it in place."""
    return np.empty(capacity, dtype=np.float64), np.empty(capacity, dtype=np.int64), np.zeros(1, np.int64)


@njit(cache=True, nogil=True)
def heap_push(keys, items, size, key, item):
    """Push; returns False (and pushes nothing) when the arrays are full."""
    n = size[0]
    if n >= keys.shape[0]:
        return False
    i = n
    size[0] = n + 1
    while i > 0:
        p = (i - 1) >> 1
        if keys[p] <= key:
            break
        keys[i] = keys[p]
        items[i] = items[p]
        i = p
    keys[i] = key
    items[i] = item
    return True


@njit(cache=True, nogil=True)
def heap_pop(keys, items, size):
    """Pop the smallest; returns (key, item). Caller checks ``size[0] > 0`` first."""
    top_k = keys[0]
    top_i = items[0]
    n = size[0] - 1
    size[0] = n
    if n > 0:
        k = keys[n]
        it = items[n]
        i = 0
        while True:
            c = 2 * i + 1
            if c >= n:
                break
            if c + 1 < n and keys[c + 1] < keys[c]:
                c += 1
            if keys[c] >= k:
                break
            keys[i] = keys[c]
            items[i] = items[c]
            i = c
        keys[i] = k
        items[i] = it
    return top_k, top_i


@njit(cache=True, nogil=True)
def heap_grow(keys, items):
    """Arrays of twice the capacity holding the same heap (for when ``heap_push`` reports full)."""
    n = keys.shape[0]
    k2 = np.empty(2 * n + 16, dtype=keys.dtype)
    i2 = np.empty(2 * n + 16, dtype=items.dtype)
    k2[:n] = keys
    i2[:n] = items
    return k2, i2

"""Per-world bitsets: the one codec that packs a boolean per world into uint32 words.

Bit ``i`` of word ``w`` is world ``32·w + i``; ``W = ceil(N / 32)`` words per
set, worlds on the *last* axis of the mask. Pad bits (worlds ``≥ N`` in the
last word) are 0. The jitted functions and their numpy twins (``*_np``, for
host code) produce the same words.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

WORD = 32


def num_words(num_worlds: int) -> int:
    """``W = ceil(N / 32)``: words per bitset over N worlds."""
    return (int(num_worlds) + WORD - 1) // WORD


def pack(mask):
    """``bool[... N]`` -> ``u32[... W]`` (bit i of word w = world 32w+i)."""
    mask = jnp.asarray(mask, bool)
    n = mask.shape[-1]
    w = num_words(n)
    pad = jnp.zeros((*mask.shape[:-1], w * WORD - n), bool)
    m = jnp.concatenate([mask, pad], axis=-1).reshape(*mask.shape[:-1], w, WORD)
    shifts = jnp.arange(WORD, dtype=jnp.uint32)
    return jnp.sum(m.astype(jnp.uint32) << shifts, axis=-1, dtype=jnp.uint32)  # disjoint bits: sum == OR


def unpack(words, *, num_worlds: int):
    """``u32[... W]`` -> ``bool[... N]``; inverse of :func:`pack`."""
    words = jnp.asarray(words, jnp.uint32)
    shifts = jnp.arange(WORD, dtype=jnp.uint32)
    m = ((words[..., :, None] >> shifts) & jnp.uint32(1)).astype(bool)
    return m.reshape(*words.shape[:-1], words.shape[-1] * WORD)[..., :num_worlds]


def popcount(words):
    """``u32[... W]`` -> ``i32[...]`` number of set bits over the last (word) axis."""
    return jnp.sum(jax.lax.population_count(words).astype(jnp.int32), axis=-1)


def full(*, num_worlds: int):
    """``u32[W]`` with the bits of the N real worlds set (pad bits 0)."""
    return pack(jnp.ones((num_worlds,), bool))


def pack_np(mask: np.ndarray) -> np.ndarray:
    """Host twin of :func:`pack`."""
    mask = np.asarray(mask, bool)
    n = mask.shape[-1]
    w = num_words(n)
    m = np.zeros((*mask.shape[:-1], w * WORD), bool)
    m[..., :n] = mask
    m = m.reshape(*mask.shape[:-1], w, WORD).astype(np.uint32)
    return np.sum(m << np.arange(WORD, dtype=np.uint32), axis=-1, dtype=np.uint32)


def unpack_np(words: np.ndarray, *, num_worlds: int) -> np.ndarray:
    """Host twin of :func:`unpack`."""
    words = np.asarray(words, np.uint32)
    m = ((words[..., :, None] >> np.arange(WORD, dtype=np.uint32)) & 1).astype(bool)
    return m.reshape(*words.shape[:-1], words.shape[-1] * WORD)[..., :num_worlds]


def full_np(num_worlds: int) -> np.ndarray:
    """Host twin of :func:`full`."""
    return pack_np(np.ones(num_worlds, bool))

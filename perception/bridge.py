"""The one torch -> JAX boundary of the perception package (DLPack).

``jax.dlpack.from_dlpack`` shares memory with contiguous CPU tensors of
float32 / bool / int32 (zero copy: an in-place torch write shows through).
Tensors that need it are made contiguous, detached, and int64 is narrowed
to int32 (a copy) unless JAX runs with x64 enabled.
"""

from __future__ import annotations

import jax
import torch

from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from mdjax.worlds import Worlds, bucket_size


def to_jax(tensor: torch.Tensor) -> jax.Array:
    """A JAX array viewing ``tensor`` (no copy when it is contiguous, detached, CPU and not int64/float64 without x64)."""
    t = tensor.detach()
    if not t.is_contiguous():
        t = t.contiguous()
    if not jax.config.jax_enable_x64:
        if t.dtype == torch.int64:
            t = t.to(torch.int32)
        elif t.dtype == torch.float64:
            t = t.to(torch.float32)
    return jax.dlpack.from_dlpack(t)


def from_jax(array: jax.Array) -> torch.Tensor:
    """A torch tensor viewing a JAX array (DLPack, no copy on CPU)."""
    return torch.from_dlpack(array)


def to_worlds(points: torch.Tensor, *, bucket: bool = False, vocab: Vocabulary = DEFAULT_VOCAB) -> Worlds:
    """Packed ``f32[N M 4]`` (or ``[T N M 4]``) worlds -> :class:`mdjax.Worlds`, validated.

    Args:
      points: packed worlds from :func:`perception.chain.lift_samples` (pad label ``vocab.pad``).
      bucket: pad M up to :func:`mdjax.worlds.bucket_size` first (a copy) so
        that batches of similar size share one jit shape.
      vocab: label vocabulary.
    """
    t = points.detach()
    if bucket:
        m = bucket_size(t.shape[-2])
        if m != t.shape[-2]:
            pad = torch.zeros(*t.shape[:-2], m - t.shape[-2], 4, dtype=t.dtype)
            pad[..., 3] = float(vocab.pad)
            t = torch.cat([t, pad], dim=-2)
    return Worlds.from_torch(t, vocab=vocab)


def shares_memory(tensor: torch.Tensor, array: jax.Array) -> bool:
    """Whether a JAX array views the tensor's buffer (for tests and diagnostics)."""
    return int(array.unsafe_buffer_pointer()) == int(tensor.data_ptr())


__all__ = ["from_jax", "shares_memory", "to_jax", "to_worlds"]

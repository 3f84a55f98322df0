"""Ragged labelled clouds and packing into the padded ``[B M 4]`` world layout (SPEC §2).

A :class:`Cloud` holds the points of a batch of samples concatenated
(sample-major): ``xyz f32[P 3]``, ``label i64[P]`` (vocabulary ids),
``sample i64[P]`` (non-decreasing sample index), ``num_samples``. Packing
pads each sample to ``M`` rows ``(x, y, z, label)`` with pad rows
``(0, 0, 0, vocab.pad)``.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
import torch

from mdjax.validate import fail
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary


@dataclasses.dataclass(frozen=True)
class Cloud:
    """Labelled points of ``num_samples`` samples, concatenated sample-major.

    Attributes:
      xyz: f32[P 3] points in metres.
      label: i64[P] vocabulary labels (never the pad label).
      sample: i64[P] sample index of each point, non-decreasing.
      num_samples: B.
    """

    xyz: torch.Tensor
    label: torch.Tensor
    sample: torch.Tensor
    num_samples: int

    def counts(self) -> torch.Tensor:
        """``i64[B]`` points per sample."""
        return torch.bincount(self.sample, minlength=self.num_samples)

    def select(self, keep: torch.Tensor) -> "Cloud":
        """The points where ``keep`` (bool[P]) is True (order preserved)."""
        if (keep.dtype == torch.bool and keep.shape == self.label.shape and self.xyz.dtype == torch.float32
                and self.label.dtype == torch.int64 and self.sample.dtype == torch.int64):
            xyz, label, sample = _select(self.xyz.contiguous().numpy(), self.label.contiguous().numpy(),
                                         self.sample.contiguous().numpy(), keep.contiguous().numpy())
            return Cloud(torch.from_numpy(xyz), torch.from_numpy(label), torch.from_numpy(sample), self.num_samples)
        return Cloud(self.xyz[keep], self.label[keep], self.sample[keep], self.num_samples)

    def of(self, b: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(xyz f32[P_b 3], label i64[P_b])`` of sample ``b``."""
        sel = self.sample == b
        return self.xyz[sel], self.label[sel]

    @classmethod
    def from_grid(cls, xyz: torch.Tensor, label: torch.Tensor, valid: torch.Tensor) -> "Cloud":
        """From per-pixel ``xyz f32[B H W 3]``, ``label i64[B H W]``, ``valid bool[B H W]``.

        Pixels that are invalid or have label -1 ("no label") are dropped.
        """
        b = xyz.shape[0]
        keep = (valid & (label >= 0)).reshape(b, -1)
        bi, pi = torch.nonzero(keep, as_tuple=True)
        flat = xyz.reshape(b, -1, 3)
        return cls(flat[bi, pi], label.reshape(b, -1)[bi, pi], bi, b)


def pack(cloud: Cloud, *, num_points: int | None = None, vocab: Vocabulary = DEFAULT_VOCAB) -> torch.Tensor:
    """Pads a ragged cloud to ``f32[B M 4]`` rows ``(x, y, z, label)``.

    Args:
      cloud: the ragged batch.
      num_points: M; default the largest sample's size (at least 1).
      vocab: label vocabulary (pad label and range check).

    Returns:
      f32[B M 4]; rows past a sample's size are ``(0, 0, 0, vocab.pad)``.

    Raises:
      ValueError: a sample larger than ``num_points``, labels outside the vocabulary,
        non-finite coordinates.
    """
    counts = cloud.counts()
    biggest = int(counts.max()) if cloud.num_samples else 0
    m = max(1, biggest) if num_points is None else int(num_points)
    if biggest > m:
        i = int(torch.argmax(counts))
        fail("num_points", f">= the largest sample ({biggest} points, sample {i})", m)
    if cloud.label.numel() and (int(cloud.label.min()) < 0 or int(cloud.label.max()) >= vocab.num_labels):
        fail("cloud.label", f"labels in [0, {vocab.num_labels - 1}]", (int(cloud.label.min()), int(cloud.label.max())))
    out = torch.empty(cloud.num_samples, m, 4, dtype=torch.float32)
    xyz = cloud.xyz.to(torch.float32).contiguous()
    status = _fill(xyz.numpy(), cloud.label.contiguous().numpy(), cloud.sample.contiguous().numpy(), counts.numpy(),
                   np.float32(vocab.pad), out.numpy()) if cloud.label.dtype == torch.int64 and \
        cloud.sample.dtype == torch.int64 and cloud.xyz.dtype == torch.float32 else 1
    if status == 2 or (status == 1 and not bool(torch.isfinite(cloud.xyz).all())):
        fail("cloud.xyz", "finite coordinates", "NaN or inf")
    if status == 0:
        return out
    # a cloud that is not sample-major: each point to row (index - first index of its sample), as before
    out = torch.zeros(cloud.num_samples, m, 4, dtype=torch.float32)
    out[..., 3] = float(vocab.pad)
    starts = torch.cumsum(counts, 0) - counts
    row = torch.arange(cloud.sample.numel()) - starts[cloud.sample]
    out[cloud.sample, row, :3] = xyz
    out[cloud.sample, row, 3] = cloud.label.to(torch.float32)
    return out


@numba.njit(cache=True, nogil=True)
def _fill(xyz, label, sample, counts, pad, out):
    """Rows ``(x, y, z, label)`` of each sample in order, then pad rows ``(0, 0, 0, pad)``. Returns 0, or
    1 when the points are not sample-major, 2 when a coordinate is not finite (``out`` unfinished)."""
    i = 0
    for b in range(out.shape[0]):
        for r in range(out.shape[1]):
            if r < counts[b]:
                if sample[i] != b:
                    return 1
                x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
                if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
                    return 2
                out[b, r, 0], out[b, r, 1], out[b, r, 2] = x, y, z
                out[b, r, 3] = np.float32(label[i])
                i += 1
            else:
                out[b, r, 0], out[b, r, 1], out[b, r, 2], out[b, r, 3] = 0.0, 0.0, 0.0, pad
    return 0


@numba.njit(cache=True, nogil=True)
def _select(xyz, label, sample, keep):
    """The rows where ``keep``, in order (the boolean indexing of :meth:`Cloud.select`, compiled)."""
    n = 0
    for i in range(keep.shape[0]):
        n += keep[i]
    out, lab, smp = np.empty((n, 3), np.float32), np.empty(n, np.int64), np.empty(n, np.int64)
    j = 0
    for i in range(keep.shape[0]):
        if keep[i]:
            out[j, 0], out[j, 1], out[j, 2] = xyz[i, 0], xyz[i, 1], xyz[i, 2]
            lab[j], smp[j] = label[i], sample[i]
            j += 1
    return out, lab, smp

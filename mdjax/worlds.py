"""The sampled-world batch: a registered pytree over padded ``[..., N, M, 4]`` arrays.

Layout (SPEC §2): rows ``(x, y, z, label)``, float32, metres, z up, floor at
z = 0; padding rows carry label ``vocab.pad`` (-1) and xyz 0. Constructors
validate eagerly and never hand a kernel a bad array.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mdjax_kernels.common import bucket_size
from mdjax_kernels.common import valid_mask as _valid_mask
from mdjax import validate
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Worlds:
    """A batch of sampled worlds.

    Attributes:
      points: f32[... N M 4] world-frame points in metres, label last; pad
        label ``vocab.pad``. ``[N M 4]`` for one task, ``[T N M 4]`` for many.
      vocab: the label vocabulary (static metadata, hashable).
    """

    points: jax.Array
    vocab: Vocabulary = dataclasses.field(default=DEFAULT_VOCAB, metadata=dict(static=True))

    # -- shape ---------------------------------------------------------------
    @property
    def num_worlds(self) -> int:
        return self.points.shape[-3]

    @property
    def num_points(self) -> int:
        return self.points.shape[-2]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.points.shape[:-3])

    def valid_mask(self):
        """``bool[... N M]``; see :func:`kernels.common.valid_mask`."""
        return _valid_mask(self.points)

    def __getitem__(self, index) -> "Worlds":
        """Indexes the leading (task) axes, e.g. ``worlds[t]`` -> ``[N M 4]``."""
        return Worlds(self.points[index], self.vocab)

    # -- constructors --------------------------------------------------------
    @classmethod
    def from_numpy(cls, points, *, vocab: Vocabulary = DEFAULT_VOCAB, field: str = "points",
                   on_device: bool = True) -> "Worlds":
        """From a ``[N M 4]`` or ``[T N M 4]`` array (validated). ``on_device=False`` keeps the validated
        numpy array (for callers that read the worlds on the host, as :func:`mdjax.generative.per_sample_statistics`
        does chunk by chunk: no copy of every world to the device and back)."""
        arr = validate.as_points(points, field=field, ranks=(3, 4), vocab=vocab)
        arr = np.where(_valid_np(arr, vocab)[..., None], arr, _pad_row(vocab))
        return cls(jnp.asarray(arr) if on_device else arr, vocab)

    @classmethod
    def from_clouds(cls, clouds: Sequence, *, num_points: int | None = None, bucket: bool = True,
                    vocab: Vocabulary = DEFAULT_VOCAB, field: str = "clouds") -> "Worlds":
        """From a ragged list of ``[M_i 4]`` clouds, one per world.

        Pads to ``num_points`` when given (raising if a cloud is larger),
        else to :func:`bucket_size` of the largest cloud (``bucket=True``) or
        exactly to it.
        """
        if len(clouds) == 0:
            validate.fail(field, "at least one cloud (N >= 1)", "an empty list")
        arrs = [validate.as_points(c, field=f"{field}[{i}]", ranks=(2,), vocab=vocab) for i, c in enumerate(clouds)]
        biggest = max(a.shape[0] for a in arrs)
        if num_points is None:
            num_points = bucket_size(biggest) if bucket else biggest
        elif biggest > num_points:
            validate.fail("num_points", f">= the largest cloud ({biggest} points)", num_points)
        return cls(jnp.asarray(pad_clouds(arrs, num_points, vocab)), vocab)

    @classmethod
    def from_open3d(cls, clouds: Sequence, labels: Sequence, *, vocab: Vocabulary = DEFAULT_VOCAB,
                    **kwargs) -> "Worlds":
        """From ``open3d.geometry.PointCloud`` objects and per-point labels.

        Args:
          clouds: N point clouds.
          labels: N label arrays ``[M_i]`` (ints), or N ints (one label per cloud).
        """
        if len(clouds) != len(labels):
            validate.fail("labels", f"one entry per cloud ({len(clouds)})", len(labels))
        out = []
        for i, (pc, lab) in enumerate(zip(clouds, labels)):
            xyz = np.asarray(pc.points, dtype=np.float32)
            out.append(_with_labels(xyz, lab, field=f"labels[{i}]"))
        return cls.from_clouds(out, vocab=vocab, **kwargs)

    @classmethod
    def from_trimesh(cls, meshes: Sequence, labels: Sequence[int], *, count: int, num_worlds: int = 1,
                     seed: int = 0, vocab: Vocabulary = DEFAULT_VOCAB, **kwargs) -> "Worlds":
        """Samples ``count`` surface points per world from labelled trimesh meshes.

        Points are distributed over the meshes in proportion to surface area
        (``trimesh.sample.sample_surface``), seeded per world, so each world is
        one labelled cloud of the same scene.
        """
        import trimesh

        if len(meshes) != len(labels):
            validate.fail("labels", f"one label per mesh ({len(meshes)})", len(labels))
        if len(meshes) == 0:
            validate.fail("meshes", "at least one mesh", "an empty list")
        face_label = np.concatenate([np.full(len(m.faces), int(l), np.float32) for m, l in zip(meshes, labels)])
        scene = trimesh.util.concatenate(list(meshes))
        clouds = []
        for n in range(num_worlds):
            xyz, face = trimesh.sample.sample_surface(scene, count, seed=seed + n)
            clouds.append(np.concatenate([xyz.astype(np.float32), face_label[face, None]], axis=1))
        return cls.from_clouds(clouds, vocab=vocab, **kwargs)

    @classmethod
    def from_torch(cls, tensor, *, vocab: Vocabulary = DEFAULT_VOCAB) -> "Worlds":
        """From a torch tensor ``[N M 4]`` / ``[T N M 4]`` through DLPack (zero-copy
        for contiguous float32 CPU tensors). Values are validated on a numpy view."""
        t = tensor.detach()
        if not t.is_contiguous():
            t = t.contiguous()
        validate.as_points(t.cpu().numpy(), field="tensor", ranks=(3, 4), vocab=vocab)
        if t.dtype != __import__("torch").float32:
            t = t.float()
        return cls(jax.dlpack.from_dlpack(t), vocab)

    # -- transforms ----------------------------------------------------------
    def fuse(self, visible, *, field: str = "visible") -> "Worlds":
        """Appends an observed cloud ``[V 4]`` to every world -> ``[... N M+V 4]``.

        SPEC §2: observed geometry is fused into every sampled world so that
        every planner and metric sees what was seen.
        """
        vis = validate.as_points(visible, field=field, ranks=(2,), vocab=self.vocab)
        vis = jnp.broadcast_to(jnp.asarray(vis), (*self.points.shape[:-2], vis.shape[0], 4))
        return Worlds(jnp.concatenate([self.points, vis], axis=-2), self.vocab)

    def to_numpy(self) -> np.ndarray:
        return np.asarray(self.points)


def _pad_row(vocab: Vocabulary) -> np.ndarray:
    return np.array([0.0, 0.0, 0.0, vocab.pad], np.float32)


def _valid_np(arr: np.ndarray, vocab: Vocabulary) -> np.ndarray:
    return arr[..., 3] != vocab.pad


def pad_clouds(clouds: Iterable[np.ndarray], num_points: int, vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """Stacks ``[M_i 4]`` clouds into ``[N num_points 4]``, filling pad rows."""
    clouds = list(clouds)
    out = np.tile(_pad_row(vocab), (len(clouds), num_points, 1))
    for i, c in enumerate(clouds):
        c = c[_valid_np(c, vocab)]
        out[i, : c.shape[0]] = c
    return out


def _with_labels(xyz: np.ndarray, lab, *, field: str) -> np.ndarray:
    lab = np.asarray(lab)
    if lab.ndim == 0:
        lab = np.full(xyz.shape[0], lab)
    if lab.shape != (xyz.shape[0],):
        validate.fail(field, f"{xyz.shape[0]} labels (one per point) or one int", f"shape {lab.shape}")
    return np.concatenate([xyz, lab.astype(np.float32)[:, None]], axis=1)

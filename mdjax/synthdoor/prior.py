"""The room–object prior π(o | r) as data, and the Bayesian room posterior over it.

Source of the table: the paper's appendix "VLM Gate and Threshold Selection",
figure ``fig:object_scene_heatmaps``, Panel A ("Matterport prior ρ_{c,o}"),
transcribed cell by cell from the TikZ source (``\\heatrow`` values are
percentages; columns Bath, Bed, Kit, Living, Office). A value is the fraction
of Matterport rooms of that type that contain at least one instance of the
class. The generator draws object presence from it, scaled per room to
MatterDoor's GT-present rate (:func:`presence_probabilities`), and the
room-prior sampler uses the same table and scaling as its (non-learned)
prior, so that prior is correct by construction: it is the well-specified
reference. Misspecified samplers replace the table by a mixture.

Room posterior (used by the room-prior sampler and the gate):

  p(r | x) ∝ p(r) · Π_o q_or^{x_o} (1 − q_or)^{1 − x_o},
  q_or = q_vis · clip(π(o | r), ε, 1 − ε),

where ``x_o ∈ {0, 1}`` says whether class o is seen in the visible cloud and
``q_vis`` is the probability that a present object is seen through the
doorway (an object can be in the room but out of view, so not seeing it is
weak evidence of absence). ``ε`` keeps a zero prior cell from making a room
type impossible outright (a single mislabelled point would otherwise veto it).
"""

from __future__ import annotations

import numpy as np

from mdjax.tasks import ROOMS
from mdjax.vocab import DEFAULT_CLASSES

#: π(o | r) in percent, rows = objects in vocabulary order (bed .. tv),
#: columns = ROOMS (bathroom, bedroom, kitchen, living_room, office).
#: Paper appendix "VLM Gate", figure fig:object_scene_heatmaps, Panel A.
PRIOR_PERCENT = {
    "bed":          (0, 93, 0, 0, 0),
    "cabinet":      (84, 60, 88, 23, 27),
    "chair":        (17, 37, 45, 71, 59),
    "microwave":    (0, 0, 38, 0, 0),
    "plant":        (15, 25, 35, 42, 20),
    "refrigerator": (0, 0, 52, 0, 0),
    "shelf":        (44, 30, 61, 33, 27),
    "sink":         (91, 0, 80, 0, 0),
    "table":        (13, 45, 59, 68, 59),
    "tv":           (0, 11, 7, 49, 24),
}
PRIOR_SOURCE = "paper appendix 'VLM Gate', fig:object_scene_heatmaps Panel A (Matterport room-object prior)"

#: MatterDoor's composition by target room (paper appendix, table
#: ``tab:app_room_generation_accounting``): contexts (= queries / 10, every context
#: is paired with the ten classes), GT-present queries and 3D instances per room.
MATTERDOOR_ROOMS = {
    #              contexts, GT queries, 3D instances
    "bathroom":    (4, 5, 6),
    "bedroom":     (25, 31, 34),
    "kitchen":     (18, 41, 56),
    "living_room": (37, 43, 57),
    "office":      (16, 24, 31),
}
MATTERDOOR_SOURCE = "paper appendix, tab:app_room_generation_accounting (MatterDoor-1k groups by target room)"
QUERIES_PER_CONTEXT = 10  # paper §"Scene--Object Pairs": each context paired with the ten classes


def room_mix() -> np.ndarray:
    """f64[5] the share of contexts per room type (``ROOMS`` order): MatterDoor's 4/25/18/37/16 %."""
    n = np.array([MATTERDOOR_ROOMS[r][0] for r in ROOMS], np.float64)
    return n / n.sum()


def presence_scale(prior=None) -> np.ndarray:
    """f64[5] α_r = (MatterDoor GT-present queries per context of room r) / Σ_o π(o | r).

    The Matterport table counts rooms that contain a class anywhere; MatterDoor's
    GT-present queries are the classes realised in the *hidden* target room after
    curation (1.16–2.28 per context, against 2.2–4.7 expected under π). Scaling π
    by α_r per room keeps the table's shape (which classes go with which room) and
    matches MatterDoor's GT-present queries per context in expectation (before the
    rule that drops instances more than 50 % inside the crop, which lowers it a little).
    Computed from the default table π, never from a sampler's prior (so every prior
    handed to :func:`presence_probabilities` gets the generator's scale).
    """
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    target = np.array([MATTERDOOR_ROOMS[r][1] / MATTERDOOR_ROOMS[r][0] for r in ROOMS], np.float64)
    corr = np.array([PRESENCE_CORRECTION[r] for r in ROOMS], np.float64)
    return corr * target / pi.sum(0)


#: Per-room factor on α_r that compensates the instances lost to placement failures and to
#: the > 50 %-inside-the-crop rule, so that GT-present queries per context (after both)
#: match MatterDoor's. Set by ``experiments/synthdoor3_calibrate.py --contexts 60`` (its own
#: seeds 910 000–910 004, never the benchmark's; two rounds: 1.0 → 1.744/1.617/1.752/1.395/1.607 →
#: these) before any sampler was scored on ``synthdoor-3``, then frozen.
PRESENCE_CORRECTION = {"bathroom": 1.924, "bedroom": 1.562, "kitchen": 1.46, "living_room": 1.37, "office": 1.644}


def presence_probabilities(prior, room: str) -> np.ndarray:
    """f64[10] P(class present | room) of the generator: ``clip(α_r · prior[:, r], 0, 1)``.

    Args:
      prior: f[10 5] a room–object table (π for the generator and the room prior;
        a mixture for misspecified samplers).
      room: one of ``ROOMS``.
    """
    if room not in ROOMS:
        raise ValueError(f"room: expected one of {ROOMS}, got {room!r}")
    pi = np.asarray(prior, np.float64)
    if pi.shape != (len(DEFAULT_CLASSES), len(ROOMS)):
        raise ValueError(f"prior: expected f[10 5], got shape {pi.shape}")
    col = ROOMS.index(room)
    return np.clip(presence_scale()[col] * pi[:, col], 0.0, 1.0)


def presence_matrix(prior=None) -> np.ndarray:
    """f64[10 5] the generator's presence probabilities for every room (:func:`presence_probabilities`)."""
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    return np.stack([presence_probabilities(pi, r) for r in ROOMS], 1)


#: Visibility probability q_vis and clipping ε of the room posterior (module docstring).
Q_VIS = 0.5
EPS = 0.01


def prior_matrix() -> np.ndarray:
    """The room–object prior.

    Returns:
      f64[10 5] π(o | r): rows objects in ``DEFAULT_CLASSES`` order, columns ``ROOMS``.
    """
    return np.array([PRIOR_PERCENT[o] for o in DEFAULT_CLASSES], np.float64) / 100.0


def room_posterior(seen, *, prior=None, room_prior=None, q_vis: float = Q_VIS, eps: float = EPS) -> np.ndarray:
    """Bayesian room posterior p(r | x) from which classes are seen (module docstring).

    Args:
      seen: bool[10] (or bool[B 10]) whether each class (vocabulary order) is seen.
      prior: f[10 5] π(o | r); default :func:`prior_matrix`.
      room_prior: f[5] p(r); default uniform.
      q_vis: probability in (0, 1] that a present object is seen.
      eps: clipping of π into [eps, 1 − eps], 0 <= eps < 0.5.

    Returns:
      f64[5] (or f64[B 5]) posterior over ``ROOMS``, summing to 1.
    """
    x = np.asarray(seen)
    if x.shape[-1:] != (len(DEFAULT_CLASSES),) or x.ndim not in (1, 2):
        raise ValueError(f"seen: expected bool[10] or bool[B 10], got shape {x.shape}")
    x = x.astype(bool)
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    if pi.shape != (len(DEFAULT_CLASSES), len(ROOMS)) or not np.all((pi >= 0) & (pi <= 1)):
        raise ValueError(f"prior: expected f[10 5] in [0, 1], got shape {pi.shape}")
    pr = np.full(len(ROOMS), 1.0 / len(ROOMS)) if room_prior is None else np.asarray(room_prior, np.float64)
    if pr.shape != (len(ROOMS),) or np.any(pr < 0) or pr.sum() <= 0:
        raise ValueError(f"room_prior: expected f[5] non-negative with positive sum, got {pr}")
    if not 0 < q_vis <= 1:
        raise ValueError(f"q_vis: expected in (0, 1], got {q_vis}")
    if not 0 <= eps < 0.5:
        raise ValueError(f"eps: expected in [0, 0.5), got {eps}")
    q = q_vis * np.clip(pi, eps, 1 - eps)                       # [10 5]
    loglik = np.where(x[..., :, None], np.log(q), np.log1p(-q)).sum(-2)  # [.. 5]
    with np.errstate(divide="ignore"):
        logp = loglik + np.log(pr)
    logp = logp - logp.max(-1, keepdims=True)
    p = np.exp(logp)
    return p / p.sum(-1, keepdims=True)


def plausibility(posterior, *, prior=None) -> np.ndarray:
    """The gate score s(c, o) = Σ_r p(r | c) π(o | r) (paper eq. vlm_room_conditioned_gate).

    Args:
      posterior: f[5] or f[B 5] room posterior.
      prior: f[10 5] π(o | r); default :func:`prior_matrix`.

    Returns:
      f64[10] (or f64[B 10]) score per class.
    """
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    p = np.asarray(posterior, np.float64)
    if p.shape[-1:] != (len(ROOMS),):
        raise ValueError(f"posterior: expected f[5] or f[B 5], got shape {p.shape}")
    return p @ pi.T

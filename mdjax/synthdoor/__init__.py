"""SynthDoor: the procedural doorway benchmark and its samplers (issue 4 §1–2).

Modules: :mod:`.prior` (room–object prior table, room posterior),
:mod:`.layout` (room shells, furniture templates and placement),
:mod:`.render` (camera, ray casting), :mod:`.generator` (contexts, tasks,
queries, files), :mod:`.sampler` (room-prior and noisy-oracle worlds).
"""

from mdjax.synthdoor.generator import GeneratorConfig, generate_context, write_benchmark
from mdjax.synthdoor.prior import plausibility, prior_matrix, room_posterior

__all__ = ["GeneratorConfig", "generate_context", "write_benchmark", "plausibility", "prior_matrix",
           "room_posterior"]

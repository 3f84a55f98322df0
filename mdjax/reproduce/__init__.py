"""``mdjax reproduce``: the SynthDoor benchmark end to end, every table and figure.

A small package of stages (:mod:`.pipeline`: :data:`STAGES`, :func:`reproduce`), each a function from
files to files with atomic, resumable state: :mod:`.config` (settings, state files, shard paths),
:mod:`.generation` (benchmark; worlds of every world source of :data:`mdjax.sources.SOURCES` and
their per-sample statistics; plans), :mod:`.merge`, :mod:`.gate`, :mod:`.report` (the output writers,
``summary.json``), :mod:`.checks`, :mod:`.html`; the paper's tables and figures are
:mod:`.tables` and :mod:`.figures` (helpers in :mod:`.common`).

Method names are world-source names: ``room_prior`` (the paper's "Ours" row here, the well-specified
reference), ``gt_oracle``, ``no_generation``, ``uniform``, ``centroid``, ``frontier``, ``noisy_oracle``,
``perception``; planning priors ``uniform``, ``one_sample``, ``room_prior`` (all N room-prior worlds),
``gt_oracle``.
"""

from mdjax.reproduce.checks import checks
from mdjax.reproduce.config import DEFAULT_METHODS, PLAN_METHODS, PLAN_SOURCE, ReproduceConfig
from mdjax.reproduce.generation import method_worlds
from mdjax.reproduce.html import write_index
from mdjax.reproduce.pipeline import STAGES, Run, Stage, reproduce
from mdjax.reproduce.report import OUTPUTS, register_output, summary_json

__all__ = ["ReproduceConfig", "reproduce", "STAGES", "Stage", "Run", "OUTPUTS", "register_output", "method_worlds",
           "checks", "summary_json", "write_index", "DEFAULT_METHODS", "PLAN_METHODS", "PLAN_SOURCE"]

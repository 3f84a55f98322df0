"""The gate study over a SynthDoor benchmark (SPEC §4 "Gate study";
paper appendix "VLM Gate and Threshold Selection").

**Score.** For a context ``c`` and a queried object ``o`` the gate score is the
room-conditioned plausibility (paper eq. ``vlm_room_conditioned_gate``)::

    s(c, o) = Σ_r p(r | c) π(o | r)

with π(o | r) the room–object prior table (:func:`mdjax.synthdoor.prior.prior_matrix`) and
p(r | c) a room posterior for the context. Without VLM weights the posterior
comes from the visible evidence: the Bayesian room posterior
(:func:`mdjax.synthdoor.prior.room_posterior`) of the classes seen in the context's visible
observed cloud (:func:`mdjax.synthdoor.sampler.seen_classes`). A VLM backend plugs in through
``posterior_fn`` (:class:`RoomPosteriorFn`): any callable that maps a context
record to f[5] over ``ROOMS``.

**Policy** at threshold γ (default :data:`GAMMA` = 0.40): a GT-absent query is
generated iff ``s ≥ γ``, otherwise skipped; a GT-present query is always kept
(when ``s < γ`` it takes the GT-present fallback path). Every query falls in
exactly one *group* (:data:`GROUPS`):

* ``gt_pass``        — GT present, ``s ≥ γ`` (a gate true positive);
* ``gt_fallback``    — GT present, ``s < γ`` (a gate miss, kept by the fallback);
* ``plausible_gen``  — GT absent, ``s ≥ γ``, room-plausible: π(o | r*) > 0 for
  the context's true room r* (the query's ``plausibility`` field);
* ``unlikely_gen``   — GT absent, ``s ≥ γ``, room-unlikely: π(o | r*) = 0;
* ``skipped_absent`` — GT absent, ``s < γ`` (no generation).

Breakpoint table (paper ``tab:gamma_threshold_breakpoints``), per γ:
*Active* = all GT-present queries + generated GT-absent queries
(= gt_pass + gt_fallback + plausible_gen + unlikely_gen); *Skipped absent* =
skipped_absent; *GT fallback* = gt_fallback; *Plausible gen.* =
plausible_gen; *Unlikely gen.* = unlikely_gen. Active + skipped = queries.

Gate accounting by room / object (paper ``tab:app_room_gate_accuracy_current``,
``tab:app_object_gate_accuracy_current``): *Pass* = queries with ``s ≥ γ``;
*TP* = gt_pass; *FN* = gt_fallback; *Gen. absent* = plausible_gen +
unlikely_gen; *Unlikely* = unlikely_gen; *Mean score* = mean s; *GT recall* =
TP / GT; *Plaus. prec.* = (Pass − Unlikely) / Pass (a passing query is
credited when it is GT present or room-plausible). Undefined ratios (empty
denominators) are ``None``.

**Calibration** (:func:`calibrate`). The paper calls π an offline-calibrated
table; we fit, by full-batch Adam (optax) on the binary cross-entropy of GT
presence over the *calibration split* of contexts only, the model::

    q(c, o) = Σ_r softmax_r(log p(r | c) / T) · sigmoid(θ_or)

with logits θ f[10 5] (initialised at logit(clip(π, ε, 1 − ε)), ε =
:data:`TABLE_EPS`) and a temperature T = exp(t) (initialised at 1), plus a
Gaussian penalty ``l2 · mean((θ − θ₀)²)`` that keeps cells with little
calibration evidence at the prior (a MAP fit). ``l2`` is chosen from
:data:`L2_GRID` by grouped :data:`CV_FOLDS`-fold cross-validation over the
contexts *of the calibration split* (held-out log-loss), then the model is
refit on the whole calibration split. The split is by context, seeded
(:func:`split_contexts`). Reported on the *evaluation split*: the expected
calibration error (:func:`expected_calibration_error`, :data:`ECE_BINS` = 10
equal-width bins over [0, 1]) and the log-loss (:func:`log_loss`,
probabilities clipped to [:data:`LOGLOSS_EPS`, 1 − :data:`LOGLOSS_EPS`]) of
the raw score s (before) and of q (after), and a reliability diagram. The
gate decisions and the breakpoint table use the raw score s (the paper's
table); the calibrated score is reported beside it, and its sweep is
computed on the evaluation split only.

Outputs of :func:`gate_study` (``OUT/gate/`` of ``mdjax reproduce``):
``decisions.jsonl``, ``summary.json``, ``gate_sweep.{md,csv,tex}``,
``gate_sweep_calibrated.*``, ``gate_by_room.*``, ``gate_by_object.*``,
``heatmaps.png``, ``gate_sweep.png``, ``reliability.png`` — all written
atomically.

Modules: :mod:`.scoring` (score, policy, groups, sweep, accounting), :mod:`.calibration`
(the calibrated model, reliability, ECE, log-loss), :mod:`.study` (:func:`gate_study`: files, tables, plots).
"""

from mdjax.synthdoor.gate import calibration, scoring, study
from mdjax.synthdoor.gate.calibration import *  # noqa: F401,F403
from mdjax.synthdoor.gate.scoring import *  # noqa: F401,F403
from mdjax.synthdoor.gate.study import *  # noqa: F401,F403

__all__ = scoring.__all__ + calibration.__all__ + study.__all__

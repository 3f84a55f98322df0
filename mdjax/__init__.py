"""mdjax: planning and evaluation over sampled, semantically labelled 3D worlds.

The public facade; modules hold the implementations:

* world model: :class:`Worlds`, :class:`Vocabulary`, :func:`bucket_size`, :func:`pad_clouds`
* files: :func:`load_worlds`, :func:`save_worlds`, :func:`read_tasks`, :func:`write_tasks`
* estimators and bounds: :func:`p_det`, :func:`p_det_reg`, :func:`empirical_prior`,
  :func:`interval`, :func:`hoeffding_eps`, :func:`hoeffding_n`, :class:`Estimate`
* generative evaluation: :func:`evaluate_gen`, :class:`GenConfig`
* metric registry: :data:`METRICS`, :class:`MetricRegistry`, :class:`TaskContext`
* baselines: :mod:`mdjax.baselines`
"""

from mdjax import devices as _devices

_devices.configure_host_devices()  # one JAX host device per core, before the backend starts

from mdjax import baselines  # noqa: E402
from mdjax.provenance import mdjax_version as _mdjax_version  # noqa: E402
from mdjax.bounds import Estimate, hoeffding_eps, hoeffding_n, interval  # noqa: E402
from mdjax.estimators import empirical_prior, p_det, p_det_reg  # noqa: E402
from mdjax.generative import GenConfig, evaluate_gen  # noqa: E402
from mdjax.io import load_worlds, save_worlds  # noqa: E402
from mdjax.registry import METRICS, Metric, MetricRegistry, TaskContext  # noqa: E402
from mdjax.tasks import SearchVolume, Task, read_tasks, write_tasks  # noqa: E402
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary  # noqa: E402
from mdjax.worlds import Worlds, bucket_size, pad_clouds  # noqa: E402

__version__ = _mdjax_version()

__all__ = [
    "DEFAULT_VOCAB", "Estimate", "GenConfig", "METRICS", "Metric", "MetricRegistry", "SearchVolume", "Task",
    "TaskContext", "Vocabulary", "Worlds", "baselines", "bucket_size", "empirical_prior", "evaluate_gen",
    "hoeffding_eps", "hoeffding_n", "interval", "load_worlds", "p_det", "p_det_reg", "pad_clouds", "read_tasks",
    "save_worlds", "write_tasks",
]

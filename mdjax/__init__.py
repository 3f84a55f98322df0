"""mdjax: planning and evaluation over sampled, semantically labelled 3D worlds."""

from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from mdjax.worlds import Worlds, bucket_size, pad_clouds

__all__ = ["DEFAULT_VOCAB", "Vocabulary", "Worlds", "bucket_size", "pad_clouds"]

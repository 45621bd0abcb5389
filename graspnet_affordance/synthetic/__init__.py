"""The synthetic world: objects, demonstrations and rendered image triplets, written in format v1.

It stands in for a recorded data set (seed Ch. 4): :mod:`.objects` holds the categories' shapes and grasp
types, :mod:`.generator` replays the collection protocol and caches the data set, :mod:`.render` is the
rasteriser and :mod:`.images` writes the stereo triplets. The stages read its output only through
:mod:`graspnet_affordance.data` (format v1), as they read any user's data set.
"""

from graspnet_affordance.synthetic.generator import GENERATOR_VERSION, SyntheticSpec, generate, load_or_generate
from graspnet_affordance.synthetic.objects import CATEGORIES, DEFAULT_CATEGORIES

__all__ = ["SyntheticSpec", "generate", "load_or_generate", "GENERATOR_VERSION", "CATEGORIES", "DEFAULT_CATEGORIES"]

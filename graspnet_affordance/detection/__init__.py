"""Detection: learned shape-model banks matched in images (seed Ch. 7).

Where things live:

* :mod:`.config` - every setting of the visual half, one frozen record per concern;
* :mod:`.bank` - :class:`ShapeModelBank`, the learned models as one typed, padded record (save, load, select);
* :mod:`.match` - matching a bank in one image (:func:`match_bank`: seeds, seed scenes, staged annealing,
  region boxes) or in a stereo pair jointly (:func:`match_bank_stereo`: Eq. 7.3's pairs, Algorithm 8), and
  turning an image into PAS (:func:`image_pas`);
* :mod:`.windows` - the sliding-window SVM hypotheses (training with scikit-learn's ``SVC``, batched scanning);
* :mod:`.learning` - codebooks and models from training fragments, the two filter steps;
* :mod:`.images` - the ImageDataModule (grasp regions, aspects, ground truth per view) and PAS per view.

:class:`~graspnet_affordance.proposer.GraspProposer` puts them together for a stereo pair.
"""

from .bank import ShapeModelBank
from .config import (
    AspectConfig,
    AssessmentConfig,
    DetectionConfig,
    FilterConfig,
    LearningConfig,
    PASConfig,
    ProposerConfig,
    WindowConfig,
)
from .match import BankMatch, StereoBankMatch, image_pas, match_bank, match_bank_stereo
from .windows import WindowClassifiers, train_window_classifiers

__all__ = ["ShapeModelBank", "AspectConfig", "AssessmentConfig", "DetectionConfig", "FilterConfig", "LearningConfig",
           "PASConfig", "ProposerConfig", "WindowConfig", "BankMatch", "StereoBankMatch", "image_pas", "match_bank",
           "match_bank_stereo", "WindowClassifiers", "train_window_classifiers"]

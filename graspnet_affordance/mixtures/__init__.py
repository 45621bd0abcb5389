"""Pose distributions, the ``PoseMixture`` grasp affordance model, batched EM and ICL (seed §5.1).

Density convention: orientation densities are taken w.r.t. the normalised
uniform (probability) measure on S³, so the uniform density is 1 (log 0);
positions are in metres with an ordinary Gaussian density in m⁻³.
"""

from .em import e_step, initial_mixtures, m_step, pose_features, run_em
from .girdle import Girdle, fit_girdle
from .icl import ZETA_SINGLE, ZETA_UNIFIED, PoseMixtureFit, fit_pose_mixture, icl_score, split_samples
from .mixture import PoseMixture, TrainablePoseMixture
from .orientation import (
    KAPPA_MAX,
    girdle_log_normalizer,
    girdle_mean_resultant,
    sample_axial,
    solve_concentration,
    watson_log_normalizer,
    watson_mean_resultant,
)
from .watson import DimrothWatson, fit_watson

__all__ = [
    "KAPPA_MAX",
    "ZETA_SINGLE",
    "ZETA_UNIFIED",
    "DimrothWatson",
    "Girdle",
    "PoseMixture",
    "PoseMixtureFit",
    "TrainablePoseMixture",
    "e_step",
    "fit_girdle",
    "fit_pose_mixture",
    "fit_watson",
    "girdle_log_normalizer",
    "girdle_mean_resultant",
    "icl_score",
    "initial_mixtures",
    "m_step",
    "pose_features",
    "run_em",
    "sample_axial",
    "solve_concentration",
    "split_samples",
    "watson_log_normalizer",
    "watson_mean_resultant",
]

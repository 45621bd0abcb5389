"""Shape matching: thin-plate splines, TPS-RPM and its stereo variant (seed §2.4.2, §7.3.1)."""

from .score import ScoreWeights, matching_score
from .stereo import (
    StereoResult,
    StereoTPSRPM,
    epipolar_error,
    stereo_candidate_pairs,
    stereo_pair_cost,
    stereo_tps_rpm,
)
from .tps import ThinPlateSystem, bending_energy, tps_fit, tps_kernel, tps_solve, tps_system, tps_warp
from .tps_rpm import TPSRPM, AnnealState, TPSRPMConfig, TPSRPMResult, tps_rpm

__all__ = [
    "ScoreWeights",
    "matching_score",
    "ThinPlateSystem",
    "bending_energy",
    "tps_fit",
    "tps_kernel",
    "tps_solve",
    "tps_system",
    "tps_warp",
    "TPSRPM",
    "TPSRPMConfig",
    "TPSRPMResult",
    "AnnealState",
    "tps_rpm",
    "StereoResult",
    "StereoTPSRPM",
    "epipolar_error",
    "stereo_candidate_pairs",
    "stereo_pair_cost",
    "stereo_tps_rpm",
]

"""Shape matching: thin-plate splines, TPS-RPM and its stereo variant (seed §2.4.2, §7.3.1)."""

from .score import ScoreWeights, matching_score
from .stereo import (
    EPIPOLAR_WEIGHT,
    StereoResult,
    StereoTPSRPM,
    epipolar_error,
    stereo_candidate_pairs,
    stereo_pair_cost,
    stereo_tps_rpm,
)
from .tps import ThinPlateSystem, bending_energy, tps_fit, tps_kernel, tps_solve, tps_system, tps_warp
from .tps_rpm import (
    BACK_MATCH,
    SEEDED,
    TPSRPM,
    AnnealState,
    MatchProblem,
    TPSRPMConfig,
    TPSRPMResult,
    match_problem,
    tps_rpm,
)
from .window import TILE_GRID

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
    "SEEDED",
    "BACK_MATCH",
    "MatchProblem",
    "match_problem",
    "TPSRPMResult",
    "AnnealState",
    "tps_rpm",
    "EPIPOLAR_WEIGHT",
    "StereoResult",
    "StereoTPSRPM",
    "epipolar_error",
    "stereo_candidate_pairs",
    "stereo_pair_cost",
    "stereo_tps_rpm",
    "TILE_GRID",
]

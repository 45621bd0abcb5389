"""The evaluation's settings (seed Ch. 8): which test views, matched against which models, recorded how."""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["EvaluateSettings"]


@dataclass(frozen=True)
class EvaluateSettings:
    """``evaluate.*`` (the proposer's stereo settings are a record of their own, ``ProposerConfig``)."""

    draws: int = 20  # random draws per image for the random baselines
    max_images: int = 0  # evaluate at most this many test views (0: all)
    match: str = "within"  # within: each view against its category's models (the seed's default); all: every model
    background: bool = True  # grey out what each test view's background image explains; false: match without it
    # a data set directory holding this data set's samples recorded or rendered again (the same sample ids, object
    # poses and rig), e.g. with clutter: the test views' images are read from it, their ground truth stays this
    # data set's ("": this data set's own images)
    test_images: str = ""
    # kept: match and record the hypotheses above each model's t*; all: also those below (matches.csv), for curves
    # over a uniform threshold (experiments/threshold_curves.py); the same Top N, slower
    matches: str = "kept"
    # kept: the models that passed both filters (the seed's evaluation); all: every learned model is matched
    # too, recorded in matches.csv with its kappa and whether it was kept (Top N still counts kept models
    # only), so curves over step II's kappa threshold come from the records (Figs. 8.71-8.80)
    models: str = "kept"
    categories: tuple[str, ...] = ()  # only these categories' test views (empty: all)
    # the region-box rule the matches are boxed with (detection.DetectionConfig's max_box_shift, max_box_scale):
    # None keeps the bank's own, the rule its thresholds t* were chosen under; a number evaluates a bank learned
    # under another rule with this one
    max_box_shift: float | None = None
    max_box_scale: float | None = None

    def __post_init__(self) -> None:
        if self.draws < 0 or self.max_images < 0:
            raise ValueError(f"draws and max_images must be >= 0 (max_images 0: all), got {self.draws}, "
                             f"{self.max_images}")
        if self.match not in ("within", "all"):
            raise ValueError(f"match: within (each view against its category's models) or all, got {self.match!r}")
        if not isinstance(self.background, bool):
            raise ValueError(f"background: true (grey out what each view's background image explains) or false "
                             f"(match test views without their background image), got {self.background!r}")
        if self.matches not in ("kept", "all"):
            raise ValueError(f"matches: kept (the hypotheses above each model's t*) or all (also those below, for "
                             f"curves over a uniform threshold), got {self.matches!r}")
        if self.models not in ("kept", "all"):
            raise ValueError(f"models: kept (the models that passed both filters) or all (every learned model "
                             f"matched and recorded too, for curves over the kappa threshold), got {self.models!r}")
        if self.max_box_shift is not None and not self.max_box_shift >= 0:
            raise ValueError(f"max_box_shift: None (the bank's) or >= 0, got {self.max_box_shift}")
        if self.max_box_scale is not None and not self.max_box_scale >= 1:
            raise ValueError(f"max_box_scale: None (the bank's) or >= 1, got {self.max_box_scale}")

    def detection(self, bank_detection):
        """The bank's matching settings (``detection.DetectionConfig``) with this evaluation's region-box rule."""
        box = {k: v for k in ("max_box_shift", "max_box_scale") if (v := getattr(self, k)) is not None}
        return replace(bank_detection, **box) if box else bank_detection

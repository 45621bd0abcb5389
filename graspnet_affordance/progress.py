"""One progress system: tqdm bars on stderr, labelled by stage and step, all off with ``progress=false``.

Every long step (rendering, proto-grasp fits, pair blocks, region extraction, bank learning, validation and
test views) shows one bar made here; the Lightning Trainers' bars are the same kind (:func:`lightning_bar`),
so stdout carries no progress output and logs stay readable.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable

__all__ = ["bar", "lightning_bar"]


def bar(iterable: Iterable | None = None, desc: str = "", enabled: bool = True, total: int | None = None):
    """A tqdm bar on stderr labelled ``desc`` (a disabled bar that still iterates when not ``enabled``); call
    ``update(n)`` on it, or iterate through it, and ``close()`` it."""
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, disable=not enabled, file=sys.stderr, dynamic_ncols=True,
                leave=False)


def lightning_bar(label: str):
    """A Lightning progress-bar callback whose bars are :func:`bar`'s kind: on stderr, labelled ``label`` instead
    of "Predicting DataLoader 0", and without Lightning's per-step metrics (the stages log their own)."""
    from pytorch_lightning.callbacks import TQDMProgressBar

    class _StageBar(TQDMProgressBar):
        def _bar(self, total_desc: str):
            return bar(desc=label, total=0)

        def init_predict_tqdm(self):
            return self._bar("predict")

        def init_test_tqdm(self):
            return self._bar("test")

        def init_validation_tqdm(self):
            return self._bar("validation")

        def init_train_tqdm(self):
            return self._bar("train")

        def init_sanity_tqdm(self):
            return self._bar("sanity")

        def get_metrics(self, trainer, pl_module):
            return {}

        def on_predict_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
            # Lightning's own resets the bar as "Predicting DataLoader 0"; this one keeps the stage's label
            if self.has_dataloader_changed(dataloader_idx):
                total = self.total_predict_batches_current_dataloader
                self.predict_progress_bar.reset(total=None if total == float("inf") else int(total))

    return _StageBar()

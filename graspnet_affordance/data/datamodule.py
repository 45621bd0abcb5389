"""LightningDataModule over a format-v1 data set: per-object pose tensors and the CV splits."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader, Dataset

from graspnet_affordance.data.folds import ObjectSplit, cv_split, em_split, leave_one_object_out
from graspnet_affordance.data.format import GraspDataset

__all__ = ["ObjectSamples", "GraspDataModule"]


@dataclass
class ObjectSamples:
    """One object's hand poses and its split indices (into its own rows).

    ``p`` (S, 3) wrist positions and ``q`` (S, 4) orientations in the object frame.
    """

    object_id: str
    rows: np.ndarray  # (S,) rows of the data set
    p: torch.Tensor
    q: torch.Tensor
    train: np.ndarray
    test: np.ndarray
    em_train: np.ndarray
    em_val: np.ndarray
    em_test: np.ndarray
    category: str | None = None
    labels: np.ndarray | None = None  # (S,) ground-truth grasp labels

    def part(self, name: str) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.as_tensor(getattr(self, name))
        return self.p[idx], self.q[idx]


class _ObjectSplits(Dataset):
    """Every split of each object at once: what a per-object model fit needs."""

    def __init__(self, objects: list[ObjectSamples]):
        self.objects = objects

    def __len__(self):
        return len(self.objects)

    def __getitem__(self, i):
        o = self.objects[i]
        out = {"object_id": o.object_id}
        for part in ("em_train", "em_val", "em_test", "train", "test"):
            out[f"p_{part}"], out[f"q_{part}"] = o.part(part)
        return out


class GraspDataModule(pl.LightningDataModule):
    """Serves each object's grasp poses with the seed's splits.

    Args:
        load: callable returning the :class:`GraspDataset` (so the module reads data only
            through format v1, whatever its source).
        fold, n_train_folds, n_folds: the per-object cross-validation experiment (Ch. 6).
        test_object: the leave-one-object-out experiment index (Ch. 8).
        split_seed: seed of every split.
        dtype: dtype of the pose tensors.
    Batches (the predict loader, what the proto-grasp stage's Trainer runs): one object per batch, every split of
    its poses in one dict (``object_id``, ``p_em_train`` (S, 3), ``q_em_train`` (S, 4), ``p_em_val``, ...,
    ``p_train``, ``p_test``), so the Trainer moves them to the stage's device.
    """

    def __init__(self, load: Callable[[], GraspDataset], fold: int = 0, n_train_folds: int = 9, n_folds: int = 10,
                 test_object: int = 0, split_seed: int = 0, dtype: torch.dtype = torch.float64):
        super().__init__()
        self._load = load
        self.fold, self.n_train_folds, self.n_folds = fold, n_train_folds, n_folds
        self.test_object, self.split_seed, self.dtype = test_object, split_seed, dtype
        self.dataset: GraspDataset | None = None
        self.objects: list[ObjectSamples] = []

    def setup(self, stage: str | None = None) -> None:
        if self.dataset is not None:
            return
        self.dataset = data = self._load()
        for obj in data.objects:
            rows = data.rows_of(obj)
            n = len(rows)
            train, test = cv_split(n, obj, self.fold, self.n_train_folds, self.n_folds, self.split_seed)
            a, b, c = em_split(train, obj, self.split_seed)
            self.objects.append(ObjectSamples(
                object_id=obj, rows=rows,
                p=torch.as_tensor(data.hand_p[rows], dtype=self.dtype),
                q=torch.as_tensor(data.hand_q[rows], dtype=self.dtype),
                train=train, test=test, em_train=a, em_val=b, em_test=c,
                category=str(data.category[rows[0]]) if data.category is not None else None,
                labels=data.grasp_label[rows] if data.grasp_label is not None else None,
            ))

    def object(self, object_id: str) -> ObjectSamples:
        return next(o for o in self.objects if o.object_id == object_id)

    def categories(self) -> dict[str, list[str]]:
        """Ground-truth category -> object ids (evaluation only)."""
        out: dict[str, list[str]] = {}
        for o in self.objects:
            out.setdefault(o.category or "", []).append(o.object_id)
        return out

    def leave_one_object_out(self) -> ObjectSplit:
        return leave_one_object_out(self.categories(), self.test_object)

    def predict_dataloader(self):
        return DataLoader(_ObjectSplits(self.objects), batch_size=None, shuffle=False)

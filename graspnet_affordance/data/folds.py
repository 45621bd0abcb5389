"""Cross-validation splits of the seed (Ch. 6 and Ch. 8), deterministic for a seed.

* 10-fold per object (Ch. 6): each object's samples are split at random into
  ``n_folds`` equal folds; fold ``fold`` is held out and the ``n_train_folds``
  folds that follow it (cyclically) are used for training.
* 2:1:1 EM split (§6.2): an object's training samples are split into an EM
  training half, a validation quarter (ICL model selection) and a test quarter
  (held-out log-likelihood).
* Leave-one-object-out (Ch. 8): per category, test object ``k``, validation
  object ``k + 1``, the others for training, rotating with ``k``.

Randomness is drawn per object from ``(seed, crc32(object_id), purpose)``, so
an object's split does not depend on which other objects are loaded.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

__all__ = ["object_rng", "fold_of", "cv_split", "em_split", "leave_one_object_out", "ObjectRoles", "ObjectSplit"]


def object_rng(seed: int, object_id: str, purpose: str) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(object_id.encode()), zlib.crc32(purpose.encode())])


def fold_of(n: int, n_folds: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) fold index of each sample: a random permutation dealt round-robin (sizes differ by <= 1)."""
    if n_folds < 2:
        raise ValueError(f"n_folds must be >= 2, got {n_folds}")
    folds = np.empty(n, dtype=np.int64)
    folds[rng.permutation(n)] = np.arange(n) % n_folds
    return folds


def cv_split(n: int, object_id: str, fold: int, n_train_folds: int, n_folds: int = 10, seed: int = 0):
    """Indices (train, test) into an object's n samples for one cross-validation experiment."""
    if not 0 <= fold < n_folds:
        raise ValueError(f"data.fold must be in [0, {n_folds - 1}], got {fold}")
    if not 1 <= n_train_folds <= n_folds - 1:
        raise ValueError(f"data.n_train_folds must be in [1, {n_folds - 1}], got {n_train_folds}")
    folds = fold_of(n, n_folds, object_rng(seed, object_id, "cv"))
    train_folds = [(fold + 1 + k) % n_folds for k in range(n_train_folds)]
    return np.flatnonzero(np.isin(folds, train_folds)), np.flatnonzero(folds == fold)


def em_split(train: np.ndarray, object_id: str, seed: int = 0):
    """Split training indices 2:1:1 into (em_train, em_val, em_test)."""
    perm = object_rng(seed, object_id, "em").permutation(np.asarray(train))
    n = len(perm)
    a, b = n // 2, n // 2 + n // 4
    return np.sort(perm[:a]), np.sort(perm[a:b]), np.sort(perm[b:])


@dataclass(frozen=True)
class ObjectRoles:
    """The objects (ids, sorted) one category gives each role of a leave-one-object-out experiment."""

    test: tuple[str, ...]
    val: tuple[str, ...]
    train: tuple[str, ...]


class ObjectSplit(dict):
    """category -> :class:`ObjectRoles` of one leave-one-object-out experiment (seed Ch. 8)."""

    def objects(self, role: str) -> set[str]:
        """Every category's objects of ``role`` (``train``, ``val`` or ``test``)."""
        return {o for roles in self.values() for o in getattr(roles, role)}

    def to_dict(self) -> dict[str, dict[str, list[str]]]:
        """``{category: {"test": [...], "val": [...], "train": [...]}}``, as the artefacts record it."""
        return {c: {k: list(v) for k, v in dataclasses.asdict(r).items()} for c, r in self.items()}


def leave_one_object_out(objects_by_category: dict[str, list[str]], k: int) -> ObjectSplit:
    """The roles of experiment k per category: test object k (mod the category's size), validation object k + 1,
    the others train.

    Objects are taken in sorted order. A category with a single object has it as the test
    object only; with two objects, no training object remains for that category.
    """
    out = ObjectSplit()
    for cat, objs in objects_by_category.items():
        objs = sorted(objs)
        n = len(objs)
        test = objs[k % n]
        val = objs[(k + 1) % n] if n > 1 else None
        train = tuple(o for o in objs if o not in (test, val))
        out[cat] = ObjectRoles((test,), (val,) if val is not None else (), train)
    return out

"""Model filtering (seed §7.2, §8.4.2): the k rule, energy top-k, kappa sweep and KSD against references."""

import math

import numpy as np
import pytest
import torch
from sklearn.metrics import cohen_kappa_score, roc_curve

from graspnet_affordance.vision.filtering import (
    cohen_kappa,
    confusion_counts,
    energy_filter,
    keep_count,
    sweep_thresholds,
)


def test_keep_count_follows_the_seed_rule():
    for m in range(0, 40):
        for girdle in (False, True):
            floor = 5 if girdle else 10
            ref = min(m, max(math.ceil(0.8 * m), floor))
            assert int(keep_count(torch.tensor(m), torch.tensor(girdle))) == ref
    # the seed's examples: few models are all kept, many lose about a fifth
    assert int(keep_count(torch.tensor(8), torch.tensor(False))) == 8
    assert int(keep_count(torch.tensor(20), torch.tensor(False))) == 16
    assert int(keep_count(torch.tensor(7), torch.tensor(True))) == 6


def test_energy_filter_keeps_the_lowest_energies_per_group_by_brute_force():
    rng = np.random.default_rng(0)
    group = rng.integers(0, 4, 60)
    girdle = np.isin(group, [1, 3])
    energy = rng.random(60)
    keep = energy_filter(torch.tensor(energy), torch.tensor(group), torch.tensor(girdle)).numpy()
    for g in range(4):
        idx = np.flatnonzero(group == g)
        m = len(idx)
        k = min(m, max(math.ceil(0.8 * m), 5 if girdle[idx[0]] else 10))
        expect = idx[np.argsort(energy[idx])[:k]]
        assert set(np.flatnonzero(keep & (group == g))) == set(expect)
    assert keep.sum() < 60  # something was removed


def _planted(M=6, V=40, seed=0):
    rng = np.random.default_rng(seed)
    label = rng.choice([-1, 0, 1], size=(M, V), p=[0.2, 0.4, 0.4])
    # better models separate correct from wrong matches more; some matches are missing (-inf)
    sep = np.linspace(0.0, 3.0, M)[:, None]
    score = rng.normal(size=(M, V)) + sep * (label == 1)
    score[rng.random((M, V)) < 0.1] = -np.inf
    return score, label


def test_kappa_matches_scikit_learn():
    score, label = _planted()
    thr = np.array([[-np.inf, -0.5, 0.0, 0.7, 1.5, 10.0]] * score.shape[0])
    tp, fp, fn, tn = confusion_counts(torch.tensor(score), torch.tensor(label), torch.tensor(thr))
    kappa = cohen_kappa(tp, fp, fn, tn).numpy()
    for i in range(score.shape[0]):
        known = label[i] >= 0
        for j, t in enumerate(thr[i]):
            pred = (score[i, known] > t).astype(int)
            truth = label[i, known]
            if len(set(pred)) == 1 and len(set(truth)) == 1:
                continue  # scikit-learn leaves this undefined
            ref = cohen_kappa_score(truth, pred)
            ref = 0.0 if np.isnan(ref) else ref
            assert kappa[i, j] == pytest.approx(ref, abs=1e-12)


def test_threshold_sweep_maximises_kappa_by_brute_force():
    score, label = _planted(seed=1)
    sw = sweep_thresholds(torch.tensor(score), torch.tensor(label))
    for i in range(score.shape[0]):
        known = label[i] >= 0
        s, y = score[i, known], label[i, known]
        finite = np.sort(s[np.isfinite(s)])
        grid = np.concatenate([[-np.inf, finite[-1] + 1], (finite[1:] + finite[:-1]) / 2])
        best = max(cohen_kappa_score(y, (s > t).astype(int)) if len(set(s > t)) > 1 else 0.0 for t in grid)
        assert float(sw.value[i]) == pytest.approx(best, abs=1e-12)
        at_star = cohen_kappa_score(y, (s > float(sw.threshold[i])).astype(int))
        assert at_star == pytest.approx(best, abs=1e-12)
    # better-separated models reach higher kappa; the planted worst one is near chance
    assert float(sw.value[-1]) > 0.6 and float(sw.value[0]) < 0.3
    assert bool(sw.value[-1] > sw.value[0])


def test_ksd_is_the_maximum_of_tpr_minus_fpr_from_the_roc_curve():
    score, label = _planted(seed=2)
    sw = sweep_thresholds(torch.tensor(score), torch.tensor(label), measure="ksd")
    for i in range(score.shape[0]):
        known = label[i] >= 0
        s = np.where(np.isfinite(score[i, known]), score[i, known], -1e9)
        fpr, tpr, _ = roc_curve(label[i, known], s)
        assert float(sw.value[i]) == pytest.approx(float(np.max(tpr - fpr)), abs=1e-12)


def test_bad_inputs_raise():
    with pytest.raises(ValueError):
        sweep_thresholds(torch.zeros(3), torch.zeros(3))
    with pytest.raises(ValueError):
        sweep_thresholds(torch.zeros(2, 3), torch.zeros(2, 3), measure="auc")
    with pytest.raises(ValueError):
        energy_filter(torch.zeros(3), torch.zeros(2), torch.zeros(3, dtype=torch.bool))

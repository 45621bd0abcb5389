"""Cross-validation folds: deterministic, disjoint, the sizes the seed's protocol implies."""

import numpy as np
import pytest

from graspnet_affordance.data.folds import cv_split, em_split, fold_of, leave_one_object_out, object_rng


@pytest.mark.parametrize("n", [120, 123, 840])
def test_folds_equal_and_deterministic(n):
    f = fold_of(n, 10, object_rng(0, "mug_1", "cv"))
    counts = np.bincount(f, minlength=10)
    assert counts.max() - counts.min() <= 1 and counts.sum() == n
    np.testing.assert_array_equal(f, fold_of(n, 10, object_rng(0, "mug_1", "cv")))
    assert not np.array_equal(f, fold_of(n, 10, object_rng(1, "mug_1", "cv")))
    assert not np.array_equal(f, fold_of(n, 10, object_rng(0, "mug_2", "cv")))


def test_cv_split_disjoint_and_rotating():
    n = 240
    tests = []
    for fold in range(10):
        for k in (1, 3, 9):
            train, test = cv_split(n, "o", fold, k)
            assert len(np.intersect1d(train, test)) == 0
            assert len(test) == n // 10 and len(train) == k * n // 10
        tests.append(cv_split(n, "o", fold, 9)[1])
    # The held-out folds of the 10 experiments partition the object's samples.
    allt = np.concatenate(tests)
    assert len(allt) == n and len(np.unique(allt)) == n
    # Fewer training folds are a subset of more (the folds that follow the held-out one).
    t3, _ = cv_split(n, "o", 4, 3)
    t9, _ = cv_split(n, "o", 4, 9)
    assert np.isin(t3, t9).all()


def test_cv_split_bounds():
    with pytest.raises(ValueError, match="data.fold"):
        cv_split(10, "o", 10, 9)
    with pytest.raises(ValueError, match="n_train_folds"):
        cv_split(10, "o", 0, 10)


def test_em_split_2_1_1():
    train = np.arange(0, 1000, 2)
    a, b, c = em_split(train, "o", seed=5)
    assert (len(a), len(b), len(c)) == (250, 125, 125)
    assert len(np.unique(np.concatenate([a, b, c]))) == 500
    assert set(np.concatenate([a, b, c])) == set(train)
    np.testing.assert_array_equal(a, em_split(train, "o", seed=5)[0])


def test_leave_one_object_out_rotation():
    cats = {"mug": [f"mug_{i}" for i in range(5)], "ball": ["ball_2", "ball_1"]}
    seen_test = set()
    for k in range(5):
        split = leave_one_object_out(cats, k)
        m = split["mug"]
        assert m.test == (f"mug_{k}",) and m.val == (f"mug_{(k + 1) % 5}",)
        assert len(m.train) == 3 and not set(m.train) & set(m.test + m.val)
        seen_test.add(m.test[0])
        assert split["ball"].train == ()
        assert split.objects("test") == {f"mug_{k}", ("ball_1", "ball_2")[k % 2]}
        assert split.to_dict()["mug"] == {"test": [f"mug_{k}"], "val": [f"mug_{(k + 1) % 5}"], "train": list(m.train)}
    assert seen_test == set(cats["mug"])

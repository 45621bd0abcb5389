import numpy as np
import pytorch_lightning as pl
import torch

from graspnet_affordance.data.datamodule import GraspDataModule
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate


def test_datamodule_serves_splits():
    data = generate(SyntheticSpec(categories=["mug", "glass"], objects_per_category=3, samples_per_type=40))
    dm = GraspDataModule(lambda: data, fold=2, n_train_folds=6)
    assert isinstance(dm, pl.LightningDataModule)
    dm.setup()
    assert len(dm.objects) == 6
    for o in dm.objects:
        n = len(o.rows)
        assert len(o.test) == n // 10 and len(o.train) == 6 * n // 10
        parts = [o.em_train, o.em_val, o.em_test]
        assert sum(map(len, parts)) == len(o.train)
        assert len(np.unique(np.concatenate(parts + [o.test]))) == len(o.train) + len(o.test)
        np.testing.assert_array_equal(o.p.numpy(), data.hand_p[o.rows])
    batch = next(iter(dm.predict_dataloader()))
    assert batch["object_id"] == dm.objects[0].object_id
    assert batch["p_em_train"].shape == (len(dm.objects[0].em_train), 3) and batch["q_em_val"].dtype == torch.float64
    torch.testing.assert_close(batch["p_test"], dm.objects[0].p[dm.objects[0].test], rtol=0, atol=0)
    loo = dm.leave_one_object_out()
    assert loo["mug"].test == ("mug_1",) and loo["mug"].val == ("mug_2",) and loo["mug"].train == ("mug_3",)

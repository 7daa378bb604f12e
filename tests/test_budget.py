"""The training budget: epochs per training-set size, and the Trainer settings a ``budget.mode=epochs`` run gets."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from geo_transfer.run.budget import apply_budget, epochs_for

from conftest import compose

TABLE = {32: 300, 64: 200, 256: 100, 4048: 20}


@pytest.mark.parametrize("n, expected", [(32, 300), (63, 300), (64, 200), (255, 200), (256, 100), (5000, 20), (8, 300)])
def test_epochs_table_takes_the_largest_size_not_above_n(n, expected):
    assert epochs_for(n, TABLE) == expected
    assert epochs_for(n, 40) == 40


@pytest.mark.parametrize("bad", [{}, {32: 0}, {0: 10}, {32: 2.5}, 0, -3, True])
def test_bad_epoch_budgets_are_rejected(bad):
    with pytest.raises(ValueError, match="budget.epochs"):
        epochs_for(100, bad)


def test_epoch_budget_sets_the_trainer(tmp_path):
    cfg = compose(["experiment=rigid_grid", "protocol=ours"], tmp_path)  # mode=epochs is the grids' default
    apply_budget(cfg, 300)  # rigid, ours: 400 epochs at every size
    t = cfg.trainer
    assert (t.max_epochs, t.max_steps, t.check_val_every_n_epoch, t.val_check_interval) == (400, -1, 1, 1.0)
    assert cfg.callbacks.early_stopping.patience == 40  # patience_epochs / val_every_n_epochs
    cfg = compose(["experiment=kitti_grid", "protocol=ours"], tmp_path)
    apply_budget(cfg, 300)  # 256 <= 300 < 512 in the F tables: 250 epochs, validated every 5, patience 100 epochs
    t = cfg.trainer
    assert (t.max_epochs, t.check_val_every_n_epoch, cfg.callbacks.early_stopping.patience) == (250, 5, 20)
    steps = compose(["experiment=rigid_grid", "budget.mode=steps"], tmp_path)
    before = OmegaConf.to_container(steps.trainer)
    apply_budget(steps, 300)
    assert OmegaConf.to_container(steps.trainer) == before  # mode=steps: trainer.max_steps as configured
    with pytest.raises(ValueError, match="budget.mode"):
        apply_budget(compose(["experiment=rigid_grid", "budget.mode=hours"], tmp_path), 300)

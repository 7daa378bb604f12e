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
    steps = compose(["experiment=rigid_grid", "budget.mode=steps", "budget.stopping=none"], tmp_path)
    before = OmegaConf.to_container(steps.trainer)
    apply_budget(steps, 300)
    assert OmegaConf.to_container(steps.trainer) == before  # mode=steps, no rule: trainer.max_steps as configured
    with pytest.raises(ValueError, match="budget.mode"):
        apply_budget(compose(["experiment=rigid_grid", "budget.mode=hours"], tmp_path), 300)


def test_a_plain_run_gets_the_authors_rule_in_validation_rounds(tmp_path):
    """A plain run (no grid, budget.mode=steps) under protocol=authors: N = max_steps // val_check_interval
    validation rounds (3000 // 250 = 12), the Trainer may run 2 N (6000 steps), the rule of the task's study
    (F: the kitti table's not-learning check on val/re1, ResNet's 3/5); under ours, and with budget.stopping=none,
    max_steps as given and no rule."""
    from geo_transfer.errors import ConfigError
    from geo_transfer.run.budget import budget_callbacks, check_budget

    cfg = compose(["task=fmatrix", "backbone=resnet152"], tmp_path)
    apply_budget(cfg, 100)
    assert cfg.trainer.max_steps == 6000
    (monitor,) = budget_callbacks(cfg, 100)
    rule = monitor.rule
    assert (rule.num_epochs, rule.min_share, rule.stops, monitor.unit) == (12, 0.6, True, "validations")
    assert (rule.not_learning.metric, rule.not_learning.threshold) == ("val/re1", 200.0)
    rigid = compose(["task=rigid", "trainer.max_steps=100", "trainer.val_check_interval=30"], tmp_path)
    apply_budget(rigid, 100)
    (monitor,) = budget_callbacks(rigid, 100)
    assert (rigid.trainer.max_steps, monitor.rule.num_epochs, monitor.rule.not_learning) == (200, 3, None)
    for overrides in (["protocol=ours"], ["budget.stopping=none"]):
        other = compose(["task=fmatrix", *overrides], tmp_path)
        apply_budget(other, 100)
        assert other.trainer.max_steps == 3000 and budget_callbacks(other, 100) == []
    with pytest.raises(ConfigError, match="val_check_interval=0.5"):
        check_budget(compose(["task=fmatrix", "trainer.val_check_interval=0.5"], tmp_path))

"""The metric recipe of ``docs/extending.md``, followed as written (the backbone and the data set recipes:
``test_add_backbone.py``, ``test_add_a_data_set.py``)."""

from __future__ import annotations

import math

import torch

from geo_transfer.geometry.rigid import denormalize_rigid
from geo_transfer.metrics import MeanOf
from geo_transfer.models.tasks import RigidTask
from geo_transfer.results.collect import lower_is_better
from geo_transfer.run.training import train

from conftest import FAST_RIGID, compose


class ShiftL1Px(MeanOf):
    """The recipe's example metric: the L1 norm of the shift error, in pixels (step 1: a class that declares its
    direction)."""

    higher_is_better = False

    def values(self, pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
        return (pred - true).abs().sum(-1)


def test_a_new_metric_is_recorded_and_read_the_way_its_class_says(tmp_path, monkeypatch):
    """Step 2 of the recipe, the task's ``make_metrics`` and ``update_metrics``; nothing else is touched, and the run
    records the metric for the model and for the zero baseline on the same pairs. Checked against the recorded L2
    error of the same pairs: per pair ``|d|_2 <= |d|_1 <= sqrt(2) |d|_2``, so the means are bound the same way."""
    make, update = RigidTask.make_metrics, RigidTask.update_metrics

    def make_metrics(self):
        metrics = make(self)
        metrics["shift_l1_px"] = ShiftL1Px()
        return metrics

    def update_metrics(self, metrics, pred, batch):
        update(self, metrics, pred, batch)
        _, shift = denormalize_rigid(pred.float(), self.max_angle_deg, self.max_shift_px)
        metrics["shift_l1_px"].update(shift, batch["shift_px"])

    monkeypatch.setattr(RigidTask, "make_metrics", make_metrics)
    monkeypatch.setattr(RigidTask, "update_metrics", update_metrics)
    record = train(compose([*FAST_RIGID, "trainer.max_steps=2", "trainer.val_check_interval=2",
                            "+trainer.limit_val_batches=1"], tmp_path))
    for block in (record["test"], record["baselines"]["zero"]):
        l1, l2 = block["shift_l1_px"], block["shift_l2_px"]
        assert l2 <= l1 <= math.sqrt(2) * l2 + 1e-9 and l2 > 0
    assert lower_is_better("shift_l1_px")  # from the class, without a table to edit

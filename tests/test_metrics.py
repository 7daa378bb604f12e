"""Metrics: values against direct formulas, NaN handling, and reduction by sums (DDP-safe)."""

import math

import numpy as np
import pytest
import torch

from geo_transfer.metrics import SED, AngleMAEDeg, RE1Pooled, ShiftL2Px


def test_shift_and_angle_against_numpy():
    rng = np.random.default_rng(0)
    p, t = rng.normal(size=(20, 2)), rng.normal(size=(20, 2))
    m = ShiftL2Px()
    m.update(torch.tensor(p[:7]), torch.tensor(t[:7]))
    m.update(torch.tensor(p[7:]), torch.tensor(t[7:]))
    assert math.isclose(float(m.compute()), np.linalg.norm(p - t, axis=1).mean(), rel_tol=1e-12)
    a = AngleMAEDeg()
    a.update(torch.tensor([10.0, -170.0]), torch.tensor([0.0, 170.0]))
    assert math.isclose(float(a.compute()), (10 + 20) / 2, rel_tol=1e-6)


def test_state_is_sums_so_a_split_dataset_reduces_to_the_whole():
    # What DDP does: each rank updates on its shard, then states are summed (dist_reduce_fx="sum").
    rng = np.random.default_rng(1)
    p, t = torch.tensor(rng.normal(size=(9, 2))), torch.tensor(rng.normal(size=(9, 2)))
    whole, r0, r1 = ShiftL2Px(), ShiftL2Px(), ShiftL2Px()
    whole.update(p, t)
    r0.update(p[:2], t[:2])
    r1.update(p[2:], t[2:])
    assert math.isclose(float((r0.total + r1.total) / (r0.count + r1.count)), float(whole.compute()))


def test_sed_skips_pairs_without_points():
    F = torch.tensor([[0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).expand(2, 3, 3) / math.sqrt(2)
    pts1 = torch.tensor([[[10.0, 20.0], [30.0, 40.0]], [[0.0, 0.0], [0.0, 0.0]]])
    pts2 = pts1 + torch.tensor([5.0, 1.0])  # one pixel off the epipolar line (same row) in y
    mask = torch.tensor([[True, True], [False, False]])
    m = SED()
    m.update(F, pts1, pts2, mask)
    assert int(m.count) == 1 and int(m.skipped) == 1
    # Rectified stereo: both epipolar lines are horizontal, each point is 1 px off: SED = 1 + 1.
    assert math.isclose(float(m.compute()), 2.0, rel_tol=1e-6)  # eps in the denominators


def test_re1_is_the_authors_half_squared_residual_pooled_over_batches():
    """The authors' RE1 divides r² = (x2ᵀ F x1)² by the squared norms of lines already normalized to unit length:
    r² / 2, whatever the lines' norms. F = [[0, 0, 0], [0, 0, -1], [0, 2, 0]] / √5 (unit Frobenius norm) gives
    r = (2 y1 - y2) / √5, with line norms a² + b² of 1/5 (F x1) and 4/5 (Fᵀ x2). By hand:
    (7, 3) -> (11, 5): r² = 1/5, RE1 = 1/10 (Sampson r² / (1/5 + 4/5) = 1/5, SED r² (5 + 5/4) = 5/4);
    (0, 1) -> (4, 0): r² = 4/5, RE1 = 2/5; (2, 2) -> (1, 1): r² = 9/5, RE1 = 9/10; (0, 0) -> (0, 3): RE1 = 9/10.
    Batch 1 (the first two points in one pair, the third in another, one masked point): (1/10 + 2/5 + 9/10) / 3 =
    7/15; batch 2 (the fourth point): 9/10; the metric, batch means averaged as the authors' epoch values:
    (7/15 + 9/10) / 2 = 41/60."""
    from geo_transfer.geometry.epipolar import re1_error, sampson_error, symmetric_epipolar_error

    F = torch.tensor([[0, 0, 0], [0, 0, -1.0], [0, 2.0, 0]], dtype=torch.float64) / math.sqrt(5)
    one = (F, torch.tensor([[7.0, 3.0]], dtype=torch.float64), torch.tensor([[11.0, 5.0]], dtype=torch.float64))
    assert float(re1_error(*one)) == pytest.approx(0.1, rel=1e-6)
    assert float(sampson_error(*one)) == pytest.approx(0.2, rel=1e-6)  # not Sampson: twice RE1 here
    assert float(symmetric_epipolar_error(*one)) == pytest.approx(1.25, rel=1e-6)
    pts1 = torch.tensor([[[7.0, 3.0], [0.0, 1.0]], [[2.0, 2.0], [50.0, 50.0]]], dtype=torch.float64)
    pts2 = torch.tensor([[[11.0, 5.0], [4.0, 0.0]], [[1.0, 1.0], [9.0, 9.0]]], dtype=torch.float64)
    mask = torch.tensor([[True, True], [True, False]])
    m = RE1Pooled()
    m.update(F.expand(2, 3, 3), pts1, pts2, mask)
    m.update(F[None], torch.tensor([[[0.0, 0.0]]], dtype=torch.float64), torch.tensor([[[0.0, 3.0]]],
                                                                                       dtype=torch.float64),
             torch.tensor([[True]]))
    assert float(m.compute()) == pytest.approx(41 / 60, rel=1e-6)


def test_a_metrics_direction_is_its_classes():
    """The results package reads which way a metric is better from the metric's class: every error of both tasks
    (and of the pose) falls, the pose AUCs rise at any threshold, and a name the project never records is an error,
    not a guess."""
    from geo_transfer.errors import GeoTransferError
    from geo_transfer.models.tasks import TASKS, higher_is_better
    from geo_transfer.results.collect import lower_is_better

    errors = ("shift_l2_px", "angle_mae_deg", "sed", "ad", "sampson", "sed_pooled", "ad_pooled", "re1", "rot_err_deg",
              "t_err_deg", "pose_failed", "loss", "failed_pairs")
    assert all(lower_is_better(key) for key in errors)
    assert not any(lower_is_better(f"pose_auc@{t}") for t in (5, 10, 20, 7.5))
    recorded = {key for task in TASKS.values() for key in task().make_metrics()}
    assert recorded <= {*errors, "pose_auc@5", "pose_auc@10", "pose_auc@20", "pose_skipped_small_t"}
    with pytest.raises(GeoTransferError, match="'accuracy' is none this project records"):
        higher_is_better("accuracy")

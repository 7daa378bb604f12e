"""Pose metrics of F estimates on data with known cameras, and the stronger classical baselines."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geo_transfer.baselines import score_baselines
from geo_transfer.data.pairs.base import collate_pairs
from geo_transfer.geometry.essential import fundamental_from_pose
from geo_transfer.geometry.fundamental import normalize_fundamental
from geo_transfer.geometry.pose import pose_auc
from geo_transfer.metrics import POSE_METRIC_KEYS, PoseAUC
from geo_transfer.models.tasks import FundamentalTask

from conftest import compose

POSE_KEYS = {"rot_err_deg", "t_err_deg", "pose_auc@5", "pose_auc@10", "pose_auc@20"}


def test_item_cameras_reproduce_the_item_f(planar_dm):
    """The crop intrinsics and GT pose of an item give its F: K2⁻ᵀ [t]× R K1⁻¹ ∝ F (both normalized)."""
    for ds in (planar_dm.train_set, planar_dm.test_set):
        for i in range(3):
            it = ds[i]
            F = fundamental_from_pose(*(it[k].double() for k in ("K1", "K2", "R", "t")))
            assert torch.allclose(normalize_fundamental(F), it["F"].double(), atol=1e-5)
            assert it["K1"][2].tolist() == [0, 0, 1] and it["K1"][1, 0] == 0


def test_gt_and_eight_point_reach_the_pose_floor_and_constant_does_not(planar_dm):
    out = score_baselines(FundamentalTask(), planar_dm, ["gt", "eight_point", "constant"])
    for name in ("gt", "eight_point"):  # planar-scene correspondences are exact
        assert out[name]["rot_err_deg"] < 1e-3 and out[name]["t_err_deg"] < 1e-3, out[name]
        assert out[name]["pose_auc@5"] == pytest.approx(1.0, abs=1e-4)
        assert out[name]["pose_failed"] == 0 and out[name]["pose_skipped_small_t"] == 0
    # One F for cameras that move at random: several degrees off, AUC@5 far from 1.
    assert out["constant"]["rot_err_deg"] > 1.0 and out["constant"]["pose_auc@5"] < 0.5
    assert POSE_KEYS <= set(out["constant"]) and out["eight_point"]["failed_pairs"] == 0


def test_sift_magsac_and_orb_ransac_estimate_f_on_planar_scenes(planar_dm):
    out = score_baselines(FundamentalTask(), planar_dm, ["constant", "sift_magsac", "orb_ransac"])
    for name in ("sift_magsac", "orb_ransac"):
        assert out[name]["sed"] < 0.2 * out["constant"]["sed"], (name, out[name], out["constant"])
        assert out[name]["rot_err_deg"] < out["constant"]["rot_err_deg"], (name, out[name])


def test_pose_metrics_skip_and_count_pairs_without_translation(planar_dm):
    batch = collate_pairs([planar_dm.test_set[i] for i in range(4)])
    batch["t"][1] = 0  # no direction to compare with
    task = FundamentalTask()
    metrics = task.make_metrics()
    F = batch["F"].clone()
    F[2] = float("nan")  # a failed estimate
    task.update_metrics(metrics, F, batch)
    got = {k: float(m.compute()) for k, m in metrics.items()}
    assert got["pose_skipped_small_t"] == 1 and got["pose_failed"] == 1
    # Two good pairs of three with a direction; the failure counts as an infinite error in the AUC.
    assert got["pose_auc@20"] == pytest.approx(2 / 3, abs=1e-4)
    assert got["rot_err_deg"] < 1e-3 and set(POSE_METRIC_KEYS) <= set(got)
    assert not FundamentalTask(pose_metrics=False).make_metrics().keys() & POSE_METRIC_KEYS


def test_pose_auc_metric_over_batches_equals_the_function():
    errs = torch.tensor([0.5, 7.0, math.inf, 2.0, 15.0, 30.0], dtype=torch.float64)
    m = PoseAUC(10)
    m.update(errs[:2])
    m.update(errs[2:])
    assert float(m.compute()) == pytest.approx(pose_auc(errs, [10])[0])


def test_model_and_baselines_report_pose_metrics(tmp_path):
    from geo_transfer.run.training import train

    cfg = compose(["task=fmatrix", "data=sample", "backbone=tiny_resnet", "trainer=cpu", "logger=none",
                   "data.batch_size=4", "data.num_workers=0", "trainer.enable_progress_bar=false", "panel_pairs=0",
                   "trainer.fast_dev_run=true", "+data.scene.train_scenes=4", "+data.scene.val_scenes=4",
                   "+data.scene.test_scenes=4", "test.baseline_names=[constant,gt,eight_point]"], tmp_path)
    m = train(cfg)
    assert POSE_KEYS <= set(m["test"])
    for name in ("constant", "gt", "eight_point"):
        assert POSE_KEYS <= set(m["baselines"][name]), name
    assert m["baselines"]["gt"]["pose_auc@5"] == pytest.approx(1.0, abs=1e-4)


KITTI_SLICE = dict(train_sequences=["01"], val_sequences=["01"], test_sequences=["01"], frame_range=[0, 21],
                   pairing="sequential", n_splits=1, num_workers=0, batch_size=8)


@pytest.fixture(scope="module")
def kitti_sequential(shared_data, tmp_path_factory):
    from geo_transfer.data.kitti.kitti_datamodule import KittiDataModule

    dm = KittiDataModule(root=str(shared_data / "kitti_odometry"), cache_dir=str(tmp_path_factory.mktemp("kitti")),
                         **KITTI_SLICE)
    dm.setup()
    return dm


@pytest.mark.realdata
def test_kitti_sequential_pose_floor_and_magsac_against_ransac(kitti_sequential):
    out = score_baselines(FundamentalTask(), kitti_sequential, ["gt", "constant", "sift_ransac", "sift_magsac"])
    # The GT pose comes from poses/01.txt, the GT F from the same poses through the crop: exact up to float32.
    assert out["gt"]["rot_err_deg"] < 0.1 and out["gt"]["t_err_deg"] < 0.1
    assert out["gt"]["pose_auc@5"] == pytest.approx(1.0, abs=1e-4)
    assert out["constant"]["rot_err_deg"] > 10 * out["gt"]["rot_err_deg"]
    assert out["constant"]["t_err_deg"] > 10 * out["gt"]["t_err_deg"]
    # MAGSAC++ is not worse than RANSAC on SED (same matches, same 1 px threshold).
    assert out["sift_magsac"]["sed"] <= out["sift_ransac"]["sed"], (out["sift_magsac"], out["sift_ransac"])
    assert out["sift_magsac"]["failed_pairs"] == 0


@pytest.mark.realdata
def test_kitti_item_cameras_agree_with_an_essential_matrix_from_the_points(kitti_sequential):
    """Independent of F: OpenCV's five-point E from the item's points and crop K gives the item's R and t."""
    import cv2

    from geo_transfer.geometry.pose import rotation_error_deg, translation_error_deg

    ds = kitti_sequential.test_set
    for i in range(0, len(ds), 5):
        it = ds[i]
        K, p1, p2 = it["K1"].double().numpy(), it["pts1"].double().numpy(), it["pts2"].double().numpy()
        assert np.allclose(it["K1"], it["K2"])  # one camera (image_0) at two frames
        cv2.setRNGSeed(0)
        # 0.1 px: the points agree with the GT F to SED < 0.01 px^2; forward motion makes t the fragile part
        E, _ = cv2.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.9999, 0.1)
        _, R, t, _ = cv2.recoverPose(E[:3], p1, p2, K)
        assert float(rotation_error_deg(torch.from_numpy(R), it["R"].double())) < 0.25, i
        assert float(translation_error_deg(torch.from_numpy(t[:, 0]), it["t"].double())) < 3.0, i


@pytest.mark.realdata
@pytest.mark.slow
def test_kitti_sequential_full_resolution_estimators(kitti_sequential):
    out = score_baselines(FundamentalTask(), kitti_sequential,
                          ["sift_ransac_full", "sift_magsac_full", "orb_ransac", "orb_ransac_full"])
    assert out["sift_magsac_full"]["sed"] <= out["sift_ransac_full"]["sed"], out
    assert out["orb_ransac"]["failed_pairs"] == 0 and out["orb_ransac_full"]["failed_pairs"] == 0, out
    # ORB finds far fewer reliable matches in a 224x224 crop than in the 1241x376 frame.
    assert out["orb_ransac_full"]["sed"] < out["orb_ransac"]["sed"], out


def test_sequential_pairs_over_a_list_of_frame_gaps(tmp_path):
    from test_data_kitti import kitti_dm, make_kitti

    from geo_transfer.data.pairs.view_pairs import frame_gaps, sequential_frame_pairs

    make_kitti(tmp_path, n_frames=6)
    dm = kitti_dm(tmp_path, tmp_path / "c", pairing="sequential", frame_gap=[1, 4])
    pairs = dm.sequence_pairs(tmp_path, "00")
    assert [(p.frame1, p.frame2) for p in pairs] == [(0, 1), (0, 4), (1, 2), (1, 5), (2, 3), (3, 4), (4, 5)]
    assert dm.cache_params()["frame_gap"] == [1, 4] and kitti_dm(tmp_path, tmp_path, frame_gap=2).frame_gap == 2
    assert sequential_frame_pairs([3, 4, 6], [1, 2]) == [(3, 4), (4, 6)]  # frames may have holes
    for bad in (0, [1, 1], [], "x"):
        with pytest.raises(ValueError, match="data.frame_gap"):
            frame_gaps(bad)


@pytest.mark.parametrize("baseline", ["sift_magsac", "orb_ransac", "eight_point"])
def test_new_baselines_through_evaluate(baseline, tmp_path):
    from geo_transfer.run.training import evaluate

    # protocol=ours: one centre-crop pass of colour images (the authors' grayscale, jittered random crops make
    # ORB on these 4 scenes no better than the constant F's rotation)
    overrides = ["task=fmatrix", "data=sample", "trainer=cpu", "logger=none", "data.num_workers=0", "protocol=ours",
                 "+data.scene.train_scenes=2", "+data.scene.val_scenes=2", "+data.scene.test_scenes=4",
                 f"baseline={baseline}", "test.baseline_names=[constant]"]
    m = evaluate(compose(overrides, tmp_path, config_name="eval"), overrides)
    assert m["baseline"] == baseline and POSE_KEYS <= set(m["test"]) and m["test"]["failed_pairs"] == 0
    constant = m["baselines"]["constant"]  # one F for random camera motions
    assert m["test"]["sed"] < 0.5 * constant["sed"] and m["test"]["rot_err_deg"] < constant["rot_err_deg"], m


@pytest.mark.slow
def test_two_rank_pose_metrics_equal_one_process(tmp_path):
    """The AUCs keep every error (concatenated over ranks), the means sums: both must match one process."""
    from test_ddp import SMALL, ddp_and_single

    overrides = ["task=fmatrix", "data=sample", "backbone=tiny_resnet", "logger=none", "data.batch_size=2",
                 "data.num_workers=0", "trainer.enable_progress_bar=false", "+data.scene.train_scenes=4",
                 "+data.scene.val_scenes=2", "+data.scene.test_scenes=5", *SMALL,
                 f"paths.cache_dir={tmp_path / 'cache'}"]
    _, ddp, one = ddp_and_single(overrides, tmp_path)
    for k in (*sorted(POSE_KEYS), "pose_failed", "pose_skipped_small_t"):
        assert ddp["test"][k] == pytest.approx(one["test"][k], rel=1e-6, abs=1e-9), k


def _auc_rank(rank: int, world: int, port: int, errors: list[float], out) -> None:
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    m = PoseAUC(10)
    m.update(torch.tensor(errors[rank::world], dtype=torch.float64))  # uneven shards: 3 and 2 errors
    out[rank] = float(m.compute())
    dist.destroy_process_group()


@pytest.mark.slow  # two spawned processes re-import torch: ~30 s on 2 cores
def test_pose_auc_gathers_every_error_across_processes():
    import socket

    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    errors = [0.5, 7.0, math.inf, 2.0, 15.0]
    out = mp.Manager().dict()
    mp.spawn(_auc_rank, args=(2, port, errors, out), nprocs=2, join=True)
    expected = pose_auc(errors, [10])[0]
    assert out[0] == out[1] == pytest.approx(expected)
    assert expected != pytest.approx(pose_auc(errors[0::2], [10])[0])  # one shard alone would differ

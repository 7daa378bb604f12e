"""The paper's protocol as the default: composed configs, window subsets, F jitter, pooled metrics, the sweep plan.

Each default is checked against the paper or the authors' code (docs/protocol.md lists them); the code paths are
checked against hand-derived values, the authors' formulas or OpenCV/torchvision references.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from test_data_kitti import H, W, make_kitti, real_dm
from test_data_kitti import kitti_dm as synthetic_dm

from geo_transfer.data.pairs.images import Jitter
from geo_transfer.data.pairs.subsets import proportional_quotas, window_anchor, window_growth_order
from geo_transfer.metrics import SED, AlgebraicPooled, SEDPooled
from geo_transfer.run.plan import JobPlan, format_plan, grid_jobs, main, plan, steps_per_epoch
from geo_transfer.run.training import train

from conftest import compose

# --- composed defaults ---------------------------------------------------------------------------------------


def test_kitti_grid_is_the_papers_f_protocol(tmp_path):
    cfg = compose(["experiment=kitti_grid"], tmp_path)
    assert (cfg.task.name, cfg.data.batch_size, cfg.optim.lr) == ("fmatrix", 8, 1e-4)
    j = cfg.data.jitter
    assert (j.brightness, j.contrast, j.blur_prob, list(j.blur_sigma), j.blur_kernel) == (0.3, 0.3, 1.0, [0.1, 0.35], 3)
    assert cfg.data.subset_mode == "window"
    assert cfg.budget.mode == "epochs" and cfg.callbacks.early_stopping.monitor == "val/loss"
    c = cfg.data.correspondences
    assert (c.sed_threshold, c.sed_resolution, c.max_points) == (0.01, "full", None)
    for data in ("kitti", "flyingthings"):
        d = compose([f"data={data}", "task=fmatrix"], tmp_path).data
        assert (d.batch_size, d.subset_mode, d.jitter.brightness) == (8, "window", 0.3)


def test_freeze_grid_is_the_papers_figure(tmp_path):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from conftest import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = hydra_compose(config_name="train", overrides=["experiment=freeze_grid"], return_hydra_config=True)
    assert (cfg.task.name, cfg.data._target_.rsplit(".", 1)[1], cfg.backbone.name) == (
        "fmatrix", "KittiDataModule", "clip_vitb32")
    assert cfg.hydra.sweeper.params["backbone.freeze_blocks"] == "0,4,8,12"  # 12: the fully frozen network
    assert cfg.backbone.freeze_stem is False and cfg.backbone.ln_post is False  # the authors'


def test_rigid_defaults_are_the_authors(tmp_path):
    cfg = compose(["experiment=rigid_grid"], tmp_path)
    j = cfg.data.jitter
    assert (j.brightness, j.contrast, j.blur_prob, list(j.blur_sigma), j.blur_kernel) == (0.3, 0.3, 1.0, [0.1, 0.35], 3)
    assert cfg.data.outside == "black" and cfg.task.monitor == "val/loss"
    assert cfg.callbacks.checkpoint.monitor == "val/loss"  # the best checkpoint is the lowest val loss
    assert cfg.budget.study == "rigid" and cfg.budget.tables.rigid.epochs[64] == 1400  # the authors' rigid Main.py
    assert compose(["experiment=rigid_grid", "protocol=ours"], tmp_path).budget.tables.rigid.epochs == 400


# --- contiguous window subsets -------------------------------------------------------------------------------


@pytest.mark.parametrize("length", [1, 2, 5, 8])
@pytest.mark.parametrize("anchor", ["head", "middle", "tail"])
def test_window_growth_is_contiguous_and_nested(anchor, length):
    order = window_growth_order(length, anchor)
    assert sorted(order.tolist()) == list(range(length))
    for L in range(1, length + 1):
        w = np.sort(order[:L])
        assert w[-1] - w[0] == L - 1  # one run of L positions, containing the run of L - 1
        if anchor == "middle":  # the authors' window: mid_start = len // 2 - L // 2
            assert w[0] == length // 2 - L // 2
    assert window_growth_order(5, "middle").tolist() == [2, 1, 3, 0, 4]


def test_window_anchor_is_head_middle_tail():
    assert [window_anchor(s, 3) for s in range(3)] == ["head", "middle", "tail"]
    with pytest.raises(ValueError, match="data.split=3"):
        window_anchor(3, 3)


def test_quotas_are_proportional_and_grow_one_at_a_time():
    sizes = [1000, 500, 100, 7]
    previous = np.zeros(4, dtype=int)
    for n in range(1, 200):
        q = proportional_quotas(sizes, n)
        assert q.sum() == n and ((q - previous) >= 0).all()  # nested across n
        assert np.abs(q - n * np.array(sizes) / sum(sizes)).max() < 1.0 + 1e-9
        previous = q
    assert proportional_quotas([2, 30], 10).tolist() == [1, 9]  # 10 * 2/32 = 0.6 -> 1, the rest to the long one
    with pytest.raises(ValueError, match="cannot take 40"):
        proportional_quotas([2, 30], 40)


def _train_frames(dm) -> list[int]:
    return sorted(r.meta["frame1"] for r in dm.train_set.records)


@pytest.mark.realdata
def test_real_kitti_window_subsets_are_contiguous_nested_and_disjoint(shared_data, tmp_path):
    """On the KITTI slice (sequence 01, frames 0-20): each split's part of 7 frames, the authors' windows."""
    root = shared_data / "kitti_odometry"
    part = {0: list(range(0, 7)), 1: list(range(7, 14)), 2: list(range(14, 21))}
    seen: dict[int, set[int]] = {}
    for split in range(3):
        frames_by_n = {}
        for n in (1, 2, 3, 5, 7):
            dm = real_dm(root, tmp_path, n=n, split=split, n_splits=3)
            dm.setup()
            assert dm.skipped["no_points_train"] == 0  # every pair of the slice has usable matches
            frames = _train_frames(dm)
            # the authors' Dataset.py get_dataloader_stereo: head [:L], mid [len//2 - L//2:][:L], tail [-L:]
            p = part[split]
            expected = p[:n] if split == 0 else p[len(p) // 2 - n // 2 :][:n] if split == 1 else p[-n:]
            assert frames == expected
            assert frames[-1] - frames[0] == n - 1  # contiguous
            frames_by_n[n] = set(frames)
        sizes = sorted(frames_by_n)
        assert all(frames_by_n[a] <= frames_by_n[b] for a, b in zip(sizes, sizes[1:], strict=False))  # nested
        seen[split] = frames_by_n[7]
    assert not (seen[0] & seen[1]) and not (seen[1] & seen[2]) and not (seen[0] & seen[2])  # disjoint splits
    random = real_dm(root, tmp_path, n=3, split=1, n_splits=3, subset_mode="random")
    random.setup()
    assert set(_train_frames(random)) <= set(part[1])


def test_window_replaces_an_unusable_pair_by_the_next_frame_of_its_window(tmp_path):
    from test_correspondences import textured_image

    make_kitti(tmp_path)
    # frame 2's right image shows another texture: no match agrees with the GT F
    cv2.imwrite(str(tmp_path / "sequences/00/image_1/000002.png"), textured_image(W, H, seed=77))
    dm = synthetic_dm(tmp_path, tmp_path / "c", n=4, n_splits=1, val_size=None, test_size=None)
    dm.setup()
    assert _train_frames(dm) == [0, 1, 3, 4]  # the window grew past frame 2, within the same sequence
    d = dm.describe()
    assert d["subset_mode"] == "window" and d["test_skipped_no_points"] == 1  # counted, never silently dropped
    with pytest.raises(ValueError, match="data.subset_mode"):
        synthetic_dm(tmp_path, tmp_path / "c", subset_mode="blocks")


# --- photometric jitter of F pairs ---------------------------------------------------------------------------


def test_f_jitter_changes_training_pixels_only(tmp_path):
    make_kitti(tmp_path)
    jitter = {"brightness": 0.3, "contrast": 0.3, "blur_prob": 1.0, "blur_sigma": [0.1, 0.35], "blur_kernel": 3}
    plain = synthetic_dm(tmp_path, tmp_path / "c", jitter=None)
    jittered = synthetic_dm(tmp_path, tmp_path / "c", jitter=jitter)
    plain.setup()
    jittered.setup()
    for i in range(len(plain.train_set)):
        torch.manual_seed(i)
        a = plain.train_set[i]
        torch.manual_seed(i)
        b = jittered.train_set[i]
        assert a["meta"]["crop_xy"] == b["meta"]["crop_xy"]  # the same crop
        torch.testing.assert_close(a["F"], b["F"], rtol=0, atol=0)  # F and the points untouched
        torch.testing.assert_close(a["pts1"], b["pts1"], rtol=0, atol=0)
        torch.testing.assert_close(a["pts2"], b["pts2"], rtol=0, atol=0)
        assert (a["img1"] - b["img1"]).abs().mean() > 1e-3 and (a["img2"] - b["img2"]).abs().mean() > 1e-3
    for stage in ("val_set", "test_set"):  # evaluation items are never jittered
        for i in range(len(getattr(plain, stage))):
            a, b = getattr(plain, stage)[i], getattr(jittered, stage)[i]
            torch.testing.assert_close(a["img1"], b["img1"], rtol=0, atol=0)
            torch.testing.assert_close(a["img2"], b["img2"], rtol=0, atol=0)


def test_jitter_blur_is_torchvisions_gaussian_blur():
    from torchvision.transforms.v2 import functional as TF

    img = (np.random.default_rng(0).random((40, 50, 3)) * 255).astype(np.uint8)
    blur_only = Jitter(brightness=0.0, contrast=0.0, blur_prob=1.0, blur_sigma=(0.3, 0.3), blur_kernel=3)
    ours = blur_only(img, np.random.default_rng(1)).astype(np.int16)
    ref = TF.gaussian_blur(torch.from_numpy(img).permute(2, 0, 1), kernel_size=[3, 3], sigma=[0.3, 0.3])
    ref = ref.permute(1, 2, 0).numpy().astype(np.int16)
    assert np.abs(ours - ref).max() <= 1  # uint8 rounding
    with pytest.raises(ValueError, match="blur_kernel=4"):
        Jitter(blur_kernel=4)
    with pytest.raises(ValueError, match="unknown keys"):
        Jitter.from_config({"brightnes": 0.3})


# --- pooled SED / AD -----------------------------------------------------------------------------------------

RECTIFIED = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=torch.float64)


def _batch(dys_per_pair: list[list[float]]):
    """Points on rows y1 = 10 and y2 = 10 + dy: under the rectified F each has SED = 2 dy² and AD = |dy|."""
    n = max(len(d) for d in dys_per_pair)
    pts1 = torch.zeros(len(dys_per_pair), n, 2, dtype=torch.float64)
    pts2 = torch.zeros_like(pts1)
    mask = torch.zeros(len(dys_per_pair), n, dtype=torch.bool)
    for b, dys in enumerate(dys_per_pair):
        for k, dy in enumerate(dys):
            pts1[b, k] = torch.tensor([5.0 + k, 10.0])
            pts2[b, k] = torch.tensor([3.0 + k, 10.0 + dy])
            mask[b, k] = True
    F = RECTIFIED.expand(len(dys_per_pair), 3, 3)
    return F, pts1, pts2, mask


def test_pooled_metrics_average_points_of_a_batch_then_batches():
    batches = [_batch([[1.0], [2.0, 2.0, 2.0]]), _batch([[0.0, 0.0]])]
    per_pair, pooled, ad = SED(), SEDPooled(), AlgebraicPooled()
    for b in batches:
        per_pair.update(*b)
        pooled.update(*b)
        ad.update(*b)
    # SED per point: batch 1: 2, 8, 8, 8; batch 2: 0, 0
    assert pooled.compute().item() == pytest.approx(((2 + 24) / 4 + 0) / 2)  # 3.25
    assert per_pair.compute().item() == pytest.approx((2 + 8 + 0) / 3)  # per pair, then over pairs
    # AD = |x2ᵀ F x1| = |y2 - y1| with this F (its Frobenius norm is sqrt(2), the points' residual dy)
    assert ad.compute().item() == pytest.approx(((1 + 6) / 4 + 0) / 2)


def test_f_run_reports_pooled_metrics_for_the_model_and_every_baseline(tmp_path):
    cfg = compose(["task=fmatrix", "data=sample", "backbone=tiny_vit", "trainer=cpu", "logger=none",
                   "data.batch_size=4", "data.num_workers=0", "trainer.enable_progress_bar=false", "panel_pairs=0",
                   "+data.scene.train_scenes=8", "+data.scene.val_scenes=4", "+data.scene.test_scenes=8",
                   "trainer.max_steps=2", "trainer.val_check_interval=2", "+trainer.limit_val_batches=1",
                   "budget.stopping=none", "task.head.hidden=[32,32]"], tmp_path)  # two steps: no stopping rule, no not-learning retry
    m = train(cfg)
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["test"].keys() >= {"sed", "sed_pooled", "ad", "ad_pooled", "re1"}
    assert on_disk["baselines"]
    for name, scores in on_disk["baselines"].items():
        assert scores.keys() >= {"sed", "sed_pooled", "ad", "ad_pooled"}, name
    assert m["baselines"]["gt"]["sed_pooled"] < 1e-6 < m["baselines"]["constant"]["sed_pooled"]


# --- the sweep plan ------------------------------------------------------------------------------------------


def test_steps_per_epoch_follows_the_training_loader():
    assert steps_per_epoch(2166, 8) == 270  # floor: the last incomplete batch is dropped
    assert steps_per_epoch(32, 8) == 4 and steps_per_epoch(5, 8) == 1  # a set inside one batch is one step
    assert steps_per_epoch(2166, 8, world=4) == 67  # ceil(2166 / 4) = 542 per rank -> 67 batches


def test_grid_jobs_replace_an_axis_from_the_command_line():
    jobs = grid_jobs(["data.n=32,64", "backbone=tiny_vit"], {"backbone": "a,b", "data.n": "1,2,3", "data.split": "0,1"})
    assert len(jobs) == 4 and all("backbone=tiny_vit" in j for j in jobs)
    assert ["backbone=tiny_vit", "data.n=32", "data.split=0"] in jobs


def test_plan_of_kitti_grid(tmp_path, capsys):
    # data.ratio=0.004 of sequences 00, 02, 03, 05 (4541, 4661, 801, 2761 frames): 18 + 18 + 8 + 11 = 55 pairs
    jobs = plan(["experiment=kitti_grid", "backbone=tiny_vit", "data.ratio=0.004,0.2", "data.split=0"])
    by_ratio = {j.pairs: j for j in jobs}
    assert (by_ratio[55].epochs, by_ratio[55].steps) == (100000, 100000 * 6)  # Main.py: 0.004 -> 100000, batch 8
    assert (by_ratio[908 + 932 + 160 + 552].epochs) == 4500
    # the paper's 32-pair point, ratio 0.002 (params.py @ 6a766cfb): 9 + 9 + 8 + 8 = 34 pairs of every frame (the
    # authors' smaller pool gives 4 x 8 = 32); 150000 epochs (ours) of 4 full batches: the 600000 steps of 0.004
    [point] = plan(["experiment=kitti_grid", "backbone=tiny_vit", "data.ratio=0.002", "data.split=0"])
    assert (point.pairs, point.epochs, point.steps) == (34, 150000, 150000 * 4) == (34, 150000, by_ratio[55].steps)
    ours = plan(["experiment=kitti_grid", "protocol=ours", "backbone=tiny_vit", "data.ratio=0.004", "data.split=0"])
    assert (ours[0].pairs, ours[0].epochs, ours[0].steps) == (55, 1000, 1000 * 6)  # our F table: 32 <= 55 < 64
    rates = tmp_path / "rates.json"
    rates.write_text(json.dumps({"tiny_vit": 100.0}))
    assert main(["plan", "experiment=kitti_grid", "protocol=ours", "backbone=tiny_vit", "data.ratio=0.004",
                 "data.split=0", "--throughput", str(rates)]) == 0
    out = capsys.readouterr().out
    assert "1 jobs, 6000 optimizer steps in total" in out
    assert f"{6000 * 8 / 100 / 3600:.2f}" in out
    assert main(["plan", "experiment=kitti_grid", "backbone=tiny_vit", "data.ratio=0.004", "data.split=0",
                 "--compare-protocols"]) == 0
    out = capsys.readouterr().out
    assert "protocol=authors: 1 jobs, 600000 optimizer steps" in out and "protocol=ours: 1 jobs, 6000" in out
    assert "100.0x the optimizer steps" in out
    text = format_plan([JobPlan("a", "x", None, 8, None, None)])
    assert "?" in text and "data.n=null" in text
    assert main(["plan", "experiment=kitti_grid", "--throughput", str(tmp_path / "missing.json")]) == 2


def test_rigid_hparam_search_is_lr_by_batch(tmp_path):
    jobs = plan(["experiment=rigid_hparams", "backbone=tiny_resnet"])
    assert sorted((j.batch, j.name.split("optim.lr=")[1]) for j in jobs) == [(4, "1e-4"), (4, "6e-5"), (32, "1e-4"),
                                                                          (32, "6e-5")]
    assert OmegaConf.to_container(compose(["experiment=rigid_hparams"], tmp_path).optim)["lr"] == 1e-4


# --- results tables ------------------------------------------------------------------------------------------


def test_summary_shows_the_pooled_table_beside_the_per_pair_one(tmp_path):
    from test_results import _record, _write_run

    from geo_transfer.results.collect import collect_runs
    from geo_transfer.results.report import summary_markdown

    for split in (0, 1):
        test = {"sed": 1.0 + split, "sed_pooled": 3.0 + split, "ad": 0.1, "ad_pooled": 0.2}
        baselines = {"constant": {"sed": 5.0, "sed_pooled": 7.0}, "gt": {"sed": 0.2, "sed_pooled": 0.3}}
        record = _record("fmatrix", "kitti", "stereo", "dino_vitb16", 32, split, test, baselines)
        _write_run(tmp_path / str(split), record, record["overrides"])
    runs = collect_runs([tmp_path])
    text = summary_markdown(runs.df)
    titles = [line for line in text.splitlines() if line.startswith("## ")]
    assert any(t.endswith("test sed") for t in titles) and any(t.endswith("test sed_pooled") for t in titles)
    assert "3.5" in text.split("test sed_pooled")[1]  # the model's pooled mean over the two splits
    assert "test sed_pooled" not in summary_markdown(runs.df, metric="sed")  # an explicit metric: that table only

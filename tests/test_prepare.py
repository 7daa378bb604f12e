"""``python -m geo_transfer.data prepare experiment=kitti_grid`` on the KITTI slice: the caches of every job are built
once, and a job of the grid started afterwards matches no pair and decodes no image."""

from __future__ import annotations

import logging

import pytest

from geo_transfer.data.commands.prepare import distinct_setups, prepare
from geo_transfer.run.plan import compose_jobs
from geo_transfer.run.training import train

from conftest import compose


def slice_overrides(root) -> list[str]:
    """What kitti_grid needs to run on the slice: sequence 01, frames 0-20, small evaluation sets."""
    return [f"data.root={root}", "data.train_sequences=[01]", "data.val_sequences=[01]", "data.test_sequences=[01]",
            "data.frame_range=[0,21]", "data.val_size=4", "data.test_size=3"]


def test_jobs_that_differ_in_the_backbone_share_one_setup(tmp_path):
    jobs = compose_jobs(["experiment=kitti_grid", f"data.root={tmp_path}", "data.ratio=0.1,0.2"])
    assert len(jobs) == 7 * 2 * 3  # backbones x sizes x splits
    setups = distinct_setups(jobs)
    assert len(setups) == 2 * 3 and all(len(names) == 7 for names, _ in setups)
    assert [cfg.data.ratio for _, cfg in setups] == [0.2] * 3 + [0.1] * 3  # largest first: the smaller are nested
    jobs = compose_jobs(["experiment=kitti_grid", "protocol=ours", f"data.root={tmp_path}", "data.ratio=null",
                         "data.n=32,64", "data.split=0"])
    assert [cfg.data.n for _, cfg in distinct_setups(jobs)] == [64, 32]


@pytest.mark.realdata
def test_a_prepared_grid_job_computes_nothing(shared_data, tmp_path, monkeypatch, caplog, capsys):
    monkeypatch.setenv("GEO_TRANSFER_CACHE", str(tmp_path / "cache"))
    data = [*slice_overrides(shared_data / "kitti_odometry"), "data.ratio=null"]  # 3 pairs: a size below any ratio
    grid = ["experiment=kitti_grid", "backbone=tiny_resnet", *data, "data.n=3", "data.split=0,1"]
    first = prepare(grid, workers=2)
    assert (first["jobs"], first["setups"]) == (2, 2)
    assert first["pairs_computed"] > 0 and first["images_decoded"] > 0
    out = capsys.readouterr().out
    assert f"matched {first['pairs_computed']} pairs and decoded {first['images_decoded']} images" in out
    assert "caches in" in out and "on disk" in out
    assert list((tmp_path / "cache" / "correspondences").glob("kitti-01-*.npz"))
    # a job of that grid (its second one), trained for two steps: every pair and image comes from the caches
    job = compose(["experiment=kitti_grid", "backbone=tiny_resnet", *data, "data.n=3", "data.split=1", "trainer=cpu",
                   "logger=none", "data.num_workers=0", "data.batch_size=2", "trainer.enable_progress_bar=false",
                   "budget.mode=steps", "trainer.max_steps=2", "trainer.val_check_interval=2", "panel_pairs=0",
                   "task.head.hidden=[32,32]"],
                  tmp_path)
    assert str(job.data.cache_dir) == str(tmp_path / "cache")
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="geo_transfer"):
        metrics = train(job)
    line = next(r.getMessage() for r in caplog.records if "caches in" in r.getMessage())
    assert "matched 0 pairs (computed 0)" in line and "images decoded 0" in line and "nothing computed" in line
    assert metrics["n_train"] == 3
    # preparing again finds everything done
    again = prepare(grid, workers=2)
    assert again["pairs_computed"] == 0 and again["images_decoded"] == 0 and again["bytes"] == first["bytes"]

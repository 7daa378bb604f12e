"""The authors' protocol (protocol=authors): the stopping rule against their loop, data ratios, grayscale inputs,
evaluation jitter and crops, the retry of runs that did not learn, the protocol configs and the sweep plan.

The stopping rule is checked against a direct transcription of the authors' ``train_model`` loop and ``utils.py``
functions (below, ``_authors_loop``) on hand-made val-loss histories whose stopping epoch is derived by hand.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from geo_transfer.data.pairs.images import build_image_array, gray3
from geo_transfer.errors import ConfigError
from geo_transfer.run.budget import apply_budget, budget_callbacks, epochs_for
from geo_transfer.run.stopping import NotLearning, StoppingRule, not_decreasing, ready_to_break
from geo_transfer.run.sweeps import next_seed, retry_dir

from conftest import compose

# --- the stopping rule ---------------------------------------------------------------------------------------


def _authors_loop(val_loss, num_epochs, share=3 / 4, val_re1=None):
    """FMatrixRegressor.train_model's epoch loop, transcribed: the 1-based epoch after which it breaks and why."""
    def nd(v, n):  # utils.not_decreasing
        x = int(n / 8)
        return sum(v[-x:]) > sum(v[-2 * x:-x]) + 0.05 * x

    def rb(v):  # utils.ready_to_break
        return (v[-1] < v[-2]) and (v[-1] < v[-3]) and (v[-1] < v[-4]) and (v[-1] < v[-5])

    seen, re1, flag = [], [], False
    for epoch in range(0, num_epochs * 2):
        seen.append(val_loss[epoch])
        if val_re1 is not None:
            re1.append(val_re1[epoch])
            if epoch == int(num_epochs * 2 / 5) and sum(re1[-100:]) / 100 > 200:
                return epoch + 1, "not_learning"
        if (epoch > int(num_epochs * share) and nd(seen, num_epochs)) or epoch > num_epochs:
            flag = True
        if flag and rb(seen):
            return epoch + 1, "ready_to_break"
    return num_epochs * 2, None


def test_utils_functions_as_the_authors_write_them():
    assert ready_to_break([5, 4, 3, 2, 1]) and not ready_to_break([1, 5, 4, 3, 2]) and not ready_to_break([2, 2])
    assert not ready_to_break([3, 3, 3, 3, 3])  # strictly below each of the previous four
    # x = int(16 / 8) = 2: the last two sum to more than the two before plus 0.1
    assert not_decreasing([1.0, 1.0, 1.0, 1.0, 1.2], 16) and not not_decreasing([1.0, 1.0, 1.0, 1.0, 1.05], 16)
    assert not_decreasing([0.5, 0.4], 7)  # x = 0: val_loss[-0:] is the whole history, the slice before it empty
    assert NotLearning(window=100, threshold=200).met([30000.0]) and not NotLearning().met([150.0] * 100)


def test_stopping_rule_stops_where_the_authors_loop_stops():
    n = 40  # int(40 * 3/4) = 30, and x = int(40 / 8) = 5 epochs in not_decreasing
    # Flat at 1.0 for 31 epochs, then 2.0 for five, then a dip: at 0-based epoch 31 the last five (1, 1, 1, 1, 2 = 6)
    # exceed the five before (5) by more than 0.25, so the flag rises; epochs 32-35 (2.0) are not strictly below the
    # four before them; epoch 36 (0.5) is: the rule stops after epoch 37 (1-based).
    losses = [1.0] * 31 + [2.0] * 5 + [0.5] + [0.4] * 50
    state = StoppingRule(num_epochs=n, min_share=0.75).run(losses)
    assert (state.stopped_epoch, state.stopped_by) == (37, "ready_to_break") == _authors_loop(losses, n)
    # A steady decrease never plateaus: the flag waits for epoch > N = 40, and epoch 41 (0-based) stops it: 42
    falling = [10.0 - 0.01 * e for e in range(100)]
    state = StoppingRule(num_epochs=n).run(falling)
    assert (state.stopped_epoch, state.stopped_by) == (42, "ready_to_break") == _authors_loop(falling, n)
    # A loss that never dips below the four before it runs the whole loop, 2 N epochs
    rising = [1.0 + 0.01 * e for e in range(100)]
    state = StoppingRule(num_epochs=n).run(rising)
    assert state.stopped_epoch is None and len(state.val_loss) == 2 * n == _authors_loop(rising, n)[0]
    # ResNet's 3/5 (int(24)): the same jump at epoch 25 raises the flag there, and the dip at epoch 30 stops it after
    # 31 epochs; with 3/4 the flag cannot rise before epoch 31, the losses then stay flat, and it runs all 80
    early = [1.0] * 25 + [2.0] * 5 + [0.5] + [0.4] * 60
    resnet = StoppingRule(num_epochs=n, min_share=0.6).run(early)
    assert (resnet.stopped_epoch, resnet.stopped_by) == (31, "ready_to_break") == _authors_loop(early, n, share=3 / 5)
    clip = StoppingRule(num_epochs=n, min_share=0.75).run(early)
    assert clip.stopped_epoch is None and len(clip.val_loss) == 80 == _authors_loop(early, n)[0]


def test_not_learning_is_checked_once_at_two_fifths_of_the_budget():
    n, losses = 50, [1.0 - 0.001 * e for e in range(100)]
    bad = [1e5] * 100  # the val RE1 (Sampson) distance of a diverged run
    rule = StoppingRule(num_epochs=n, not_learning=NotLearning())
    state = rule.run(losses, bad)
    assert (state.stopped_epoch, state.stopped_by, state.not_learning) == (21, "not_learning", True)
    assert _authors_loop(losses, n, val_re1=bad) == (21, "not_learning")
    good = rule.run(losses, [1.0] * 100)
    assert good.not_learning is False and good.stopped_by == "ready_to_break"
    observed = StoppingRule(num_epochs=n, not_learning=NotLearning(), stops=False).run(losses, bad)
    assert observed.not_learning is True and observed.stopped_epoch is None  # recorded, never acted on


def test_budget_of_a_kitti_grid_job(tmp_path):
    cfg = compose(["experiment=kitti_grid", "data.ratio=0.05", "backbone=resnet152"], tmp_path)
    apply_budget(cfg, 638)
    assert (cfg.trainer.max_epochs, cfg.trainer.check_val_every_n_epoch) == (2 * 14000, 1)  # Main.py: 0.05 -> 14000
    assert cfg.callbacks.early_stopping is None  # the authors' rule replaces early stopping
    (monitor,) = budget_callbacks(cfg, 638)
    assert (monitor.rule.num_epochs, monitor.rule.min_share, monitor.rule.stops) == (14000, 0.6, True)  # ResNet: 3/5
    ours = compose(["experiment=kitti_grid", "data.ratio=0.05", "protocol=ours"], tmp_path)
    apply_budget(ours, 638)  # ours: by the pairs the ratio gives: 512 <= 638 -> 150 epochs, validating every 2
    assert (ours.trainer.max_epochs, ours.trainer.check_val_every_n_epoch) == (150, 2)
    assert ours.callbacks.early_stopping.patience == 20
    with pytest.raises(ConfigError, match="data.ratio=0.07 has no entry"):
        apply_budget(compose(["experiment=kitti_grid", "data.ratio=0.07"], tmp_path), 900)
    with pytest.raises(ConfigError, match="set data.ratio"):
        apply_budget(compose(["experiment=kitti_grid", "data.ratio=null", "data.n=32"], tmp_path), 32)
    assert epochs_for(0.0375, {0.0375: 18000, 0.05: 14000}, exact=True) == 18000


def test_stopping_state_survives_a_checkpoint(tmp_path):
    from geo_transfer.run.stopping import BudgetMonitor

    monitor = BudgetMonitor(StoppingRule(num_epochs=40))
    losses = [2.0 - 0.03 * e for e in range(25)] + [1.0] * 6
    for loss in losses[:20]:
        monitor.rule.update(monitor.state, loss)
    resumed = BudgetMonitor(StoppingRule(num_epochs=40))
    resumed.load_state_dict(json.loads(json.dumps(monitor.state_dict())))  # through a checkpoint's (JSON-able) state
    for loss in losses[20:]:
        monitor.rule.update(monitor.state, loss)
        resumed.rule.update(resumed.state, loss)
    assert resumed.state_dict() == monitor.state_dict()


# --- configs ---------------------------------------------------------------------------------------------------


def test_kitti_grid_is_the_authors_protocol_and_ours_on_request(tmp_path):
    cfg = compose(["experiment=kitti_grid"], tmp_path)
    assert (cfg.protocol, cfg.seed, cfg.test.ckpt, cfg.test.passes) == ("authors", 42, "last", 10)
    assert (cfg.data.grayscale, cfg.data.eval_crop, cfg.data.eval_jitter, cfg.data.val_window) == (True, "random",
                                                                                                    True, True)
    table = cfg.budget.tables.kitti
    assert (table.size_axis, table.epochs[0.2], table.epochs[0.004], table.min_share) == ("ratio", 4500, 100000, 0.75)
    ours = compose(["experiment=kitti_grid", "protocol=ours"], tmp_path)
    assert (ours.protocol, ours.seed, ours.test.ckpt, ours.test.passes, ours.data.grayscale) == ("ours", 0, "best", 1,
                                                                                                  False)
    assert ours.budget.stopping == "early_stopping" and ours.budget.tables.kitti.epochs[32] == 1000
    for experiment in ("demo", "transfer_mini", "mini_study"):
        assert compose([f"experiment={experiment}"], tmp_path).protocol == "ours"
    assert compose([], tmp_path).protocol == "authors"  # a plain run is the paper's: see docs/protocol.md


def test_freeze_grid_ends_at_the_fully_frozen_network(tmp_path):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from geo_transfer.models.freezing import frozen_groups

    from conftest import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = hydra_compose(config_name="train", overrides=["experiment=freeze_grid"], return_hydra_config=True)
    assert cfg.hydra.sweeper.params["backbone.freeze_blocks"] == "0,4,8,12"
    groups = [["stem"]] + [[f"block{i}"] for i in range(12)]
    assert frozen_groups(groups, 12) == {"stem", *(f"block{i}" for i in range(12))}  # everything: fully frozen
    assert "stem" not in frozen_groups(groups, 8)  # the authors' k < 12: the stem trains


# --- data --------------------------------------------------------------------------------------------------------


def test_gray3_is_torchvisions_grayscale():
    import torch
    from torchvision.transforms.v2 import functional as TF

    img = (np.random.default_rng(0).random((20, 30, 3)) * 255).astype(np.uint8)
    ref = TF.rgb_to_grayscale(torch.from_numpy(img).permute(2, 0, 1), num_output_channels=3).permute(1, 2, 0).numpy()
    assert np.abs(gray3(img).astype(int) - ref.astype(int)).max() <= 1  # rounding
    arr = build_image_array([lambda: img], ["x"], 16, None, "t", grayscale=True)
    assert (arr[..., 0] == arr[..., 1]).all() and (arr[..., 1] == arr[..., 2]).all()


def test_ratio_windows_are_the_authors_lengths(tmp_path):
    from test_data_kitti import kitti_dm, make_kitti

    make_kitti(tmp_path)
    dm = kitti_dm(tmp_path, tmp_path / "c", ratio=0.5, n_splits=1, val_size=None, test_size=None)
    dm.setup()
    frames = sorted(r.meta["frame1"] for r in dm.train_set.records)
    assert frames == list(range(8))  # 12 frames: int(12 * 0.5) = 6 < 8, the authors' shortest window, at the head
    assert dm.describe()["ratio"] == 0.5
    with pytest.raises(ConfigError, match="both give the training size"):
        kitti_dm(tmp_path, tmp_path / "c", ratio=0.5, n=4)


@pytest.mark.realdata
def test_real_kitti_ratio_window_and_val_window(shared_data, tmp_path):
    from test_data_kitti import real_dm

    root = shared_data / "kitti_odometry"
    dm = real_dm(root, tmp_path, ratio=0.3, n_splits=1, split=0, val_window=True, val_size=None)
    dm.setup()
    # 21 frames of sequence 01: int(21 * 0.3) = 6 < 8, so the authors' shortest window, 8 frames, at the head
    assert sorted(r.meta["frame1"] for r in dm.train_set.records) == list(range(8))
    assert len(dm.val_set) == 8 - dm.skipped.get("no_points_val", 0)


def test_eval_jitter_and_random_eval_crops_are_seeded(planar_dm, tmp_path):
    from geo_transfer.data.sample.planar_datamodule import PlanarDataModule

    kw = dict(train_photos=["astronaut"], val_photos=["camera"], test_photos=["coffee"], n_splits=1, batch_size=2,
              num_workers=0, scene={"train_scenes": 4, "val_scenes": 2, "test_scenes": 2},
              cache_dir=str(tmp_path / "c"))
    plain, random = PlanarDataModule(**kw), PlanarDataModule(**kw, eval_crop="random")
    plain.setup()
    random.setup()
    assert plain.test_set[0]["meta"]["crop_xy"] == (16, 16)  # centred in 256 -> 224
    crops = {random.test_set[i]["meta"]["crop_xy"] for i in range(len(random.test_set))}
    assert crops != {(16, 16)} and random.test_set[0]["meta"]["crop_xy"] == random.test_set[0]["meta"]["crop_xy"]
    with pytest.raises(ConfigError, match="data.eval_crop"):
        PlanarDataModule(**kw, eval_crop="corner")


# --- the retry rule -------------------------------------------------------------------------------------------


def test_retry_seeds_and_directories():
    assert [next_seed([42, 300, 500], s) for s in (42, 300, 500, 7)] == [300, 500, None, None]
    out = Path("/s/backbone=x,data.ratio=0.2,data.split=0")
    assert retry_dir(out, 300).name == "backbone=x,data.ratio=0.2,data.split=0,seed=300"
    assert retry_dir(retry_dir(out, 300), 500).name == "backbone=x,data.ratio=0.2,data.split=0,seed=500"


def test_a_run_that_did_not_learn_is_retried_with_the_next_seed(tmp_path, monkeypatch):
    from geo_transfer.run import sweeps

    cfg = compose(["experiment=kitti_grid"], tmp_path)
    calls = []

    def fake_train(again):
        calls.append((again.seed, Path(again.paths.output_dir).name, again.retry_of))
        learned = again.seed == 500
        return sweeps.retry_not_learning(again, Path(again.paths.output_dir),
                                         {"training": {"not_learning": not learned}, "seed": again.seed}, fake_train)

    out = tmp_path / "run"
    result = sweeps.retry_not_learning(cfg, out, {"training": {"not_learning": True}}, fake_train)
    assert calls == [(300, "run,seed=300", "run"), (500, "run,seed=500", "run,seed=300")] and result["seed"] == 500
    ours = compose(["experiment=kitti_grid", "protocol=ours"], tmp_path)
    assert sweeps.retry_not_learning(ours, out, {"training": {"not_learning": True}}, fake_train)["training"]


def test_results_with_and_without_the_retried_runs(tmp_path):
    from test_results import _record, _write_run

    from geo_transfer.results.collect import collect_runs, select_attempts

    for name, seed, sed, failed, retry_of in (("a", 42, 900.0, True, None), ("a,seed=300", 300, 1.0, False, "a"),
                                              ("b", 42, 2.0, False, None)):
        record = _record("fmatrix", "kitti", "stereo", "dino_vitb16", 32, 0 if name.startswith("a") else 1,
                         {"sed": sed}, {})
        record.update(seed=seed, training={"not_learning": failed}, retry_of=retry_of)
        _write_run(tmp_path / name, record, [])
    df = collect_runs([tmp_path]).df
    first, replaced = select_attempts(df, "first"), select_attempts(df, "replace")
    assert sorted(first.test_sed) == [2.0, 900.0] and sorted(replaced.test_sed) == [1.0, 2.0]
    assert math.isclose(first.test_sed.mean(), 451.0) and math.isclose(replaced.test_sed.mean(), 1.5)
    assert df.not_learning.tolist().count(True) == 1

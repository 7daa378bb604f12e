"""End to end on the embedded sample data: train, checkpoint, evaluate, metrics.json, reproducibility."""

import json

import pytest
import torch

from geo_transfer.run.stored_config import CONFIG_KEY
from geo_transfer.run.training import evaluate, train

from conftest import FAST_RIGID, compose

SHORT = ["trainer.max_steps=3", "trainer.val_check_interval=3", "+trainer.limit_val_batches=2"]


def test_fast_dev_run_writes_complete_metrics(tmp_path):
    cfg = compose([*FAST_RIGID, "trainer.fast_dev_run=true"], tmp_path)
    m = train(cfg)
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(m))
    for key in ("task", "data", "backbone", "n_train", "split", "seed", "params", "test", "baselines"):
        assert key in m, key
    assert (m["task"], m["data"], m["backbone"], m["family"]) == ("rigid", "sample", "tiny_resnet", "cnn")
    assert m["params"]["trainable"] == m["params"]["total"] > m["params"]["backbone"] > 0
    assert set(m["test"]) >= {"shift_l2_px", "angle_mae_deg"}
    assert set(m["baselines"]["zero"]) == {"shift_l2_px", "angle_mae_deg"}
    # The zero predictor's errors are the sizes of the true transforms: U[-32, 32]^2 and U[-30, 30].
    assert 15 < m["baselines"]["zero"]["shift_l2_px"] < 35 and 8 < m["baselines"]["zero"]["angle_mae_deg"] < 22
    assert not (tmp_path / "run" / "failed.json").exists()


def test_train_checkpoint_evaluate_round_trip(tmp_path):
    cfg = compose([*FAST_RIGID, *SHORT, "logger=tensorboard", "trainer.log_every_n_steps=1"], tmp_path)
    m = train(cfg)
    run = tmp_path / "run"
    best, last = run / "checkpoints" / "best.ckpt", run / "checkpoints" / "last.ckpt"
    assert best.is_file() and last.is_file() and m["checkpoint"] == str(best)
    ckpt = torch.load(best, map_location="cpu", weights_only=True)
    assert ckpt[CONFIG_KEY]["backbone"]["name"] == "tiny_resnet"
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run / "tb"))
    events.Reload()
    assert {"train/loss", "val/loss", "val/shift_l2_px", "val/angle_mae_deg"} <= set(events.Tags()["scalars"])
    assert any(t.startswith("val/pairs") for t in events.Tags()["images"])  # predicted vs true transform
    # Evaluate rebuilds the model from the config stored in the checkpoint: same pairs, same numbers.
    ecfg = compose(["logger=none", "trainer=cpu", f"ckpt_path={best}"], tmp_path / "eval", config_name="eval")
    e = evaluate(ecfg, overrides=[f"ckpt_path={best}"])
    assert e["backbone"] == "tiny_resnet" and e["data"] == "sample"
    for k in ("shift_l2_px", "angle_mae_deg"):
        assert e["test"][k] == pytest.approx(m["test"][k], rel=1e-5)
    assert e["baselines"]["zero"] == pytest.approx(m["baselines"]["zero"])
    assert json.loads((tmp_path / "eval" / "run" / "metrics.json").read_text())["test"] == e["test"]


def test_same_seed_same_metrics(tmp_path):
    runs = [train(compose([*FAST_RIGID, *SHORT, "seed=3"], tmp_path / str(i)))["test"] for i in range(2)]
    assert runs[0] == runs[1]
    other = train(compose([*FAST_RIGID, *SHORT, "seed=4"], tmp_path / "other"))["test"]
    assert other != runs[0]


def test_baseline_evaluation_without_a_checkpoint(tmp_path):
    cfg = compose([*FAST_RIGID, "baseline=zero"], tmp_path, config_name="eval")
    e = evaluate(cfg, overrides=["baseline=zero"])
    assert e["test"] == pytest.approx(e["baselines"]["zero"])


def test_fmatrix_run_on_planar_scenes_reports_the_f_baselines(tmp_path):
    cfg = compose(["task=fmatrix", "data=sample", "backbone=tiny_vit", "trainer=cpu", "logger=tensorboard",
                   "data.batch_size=4", "data.num_workers=0", "trainer.enable_progress_bar=false",
                   "+data.scene.train_scenes=8", "+data.scene.val_scenes=4", "+data.scene.test_scenes=8", *SHORT,
                   "trainer.log_every_n_steps=1", "budget.stopping=none", "task.head.hidden=[32,32]"], tmp_path)  # no not-learning retry
    m = train(cfg)
    assert (m["task"], m["data"], m["family"]) == ("fmatrix", "sample", "vit")
    assert set(m["test"]) >= {"sed", "ad", "sampson"}
    assert set(m["baselines"]) == {"constant", "gt"}
    assert m["baselines"]["gt"]["sed"] < 1e-6 < m["baselines"]["constant"]["sed"]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / "run" / "tb"))
    events.Reload()
    assert {"train/sed_loss", "val/sed"} <= set(events.Tags()["scalars"])
    assert "train/sed" not in events.Tags()["scalars"]  # the loss term is not named like the per-pair metric
    assert any(t.startswith("val/pairs") for t in events.Tags()["images"])  # epipolar lines, true vs predicted


def test_test_time_crop_passes_average_model_and_baselines_alike(tmp_path):
    one = evaluate(compose([*FAST_RIGID, "baseline=zero"], tmp_path / "a", config_name="eval"), ["baseline=zero"])
    two = evaluate(compose([*FAST_RIGID, "baseline=zero", "test.passes=2"], tmp_path / "b", config_name="eval"),
                   ["baseline=zero"])
    assert two["test"] == pytest.approx(two["baselines"]["zero"])  # the same crops for both
    # Random crops change the pairs but not the transforms: the zero predictor's error is unchanged.
    assert two["test"]["shift_l2_px"] == pytest.approx(one["test"]["shift_l2_px"])

"""The paper's question on real published weights, end to end: pretrained vs random EfficientNet-Lite0 over
training sizes (``experiment=transfer_mini`` + the results package), and cross-domain transfer of the F task."""

import json
import os
import subprocess
import sys

import pandas as pd
import pytest

from geo_transfer.models.backbones import sha256_of
from geo_transfer.run.training import train

from conftest import ROOT, compose

LITE = ["backbone=efficientnet_lite0", "backbone.freeze_blocks=4"]


def _env(tmp_path):
    return {**os.environ, "HF_HUB_OFFLINE": "1", "GEO_TRANSFER_LOGS": str(tmp_path / "logs"),
            "GEO_TRANSFER_CACHE": str(tmp_path / "cache"), "GEO_TRANSFER_WEIGHTS": str(tmp_path / "weights")}


@pytest.mark.slow
def test_transfer_mini_sweep_gives_one_curve_per_init(tmp_path):
    small = ["data.n=16,32", "trainer.max_steps=4", "trainer.val_check_interval=2", "+trainer.limit_val_batches=1",
             "data.scene.train_scenes=32", "data.scene.val_scenes=4", "data.scene.test_scenes=4", "data.batch_size=4"]
    r = subprocess.run([sys.executable, str(ROOT / "train.py"), "-m", "experiment=transfer_mini", *small],
                       capture_output=True, text=True, env=_env(tmp_path), timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    sweep = tmp_path / "logs" / "multiruns" / "transfer_mini"
    records = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/metrics.json"))]
    assert len(records) == 4
    weights = tmp_path / "weights" / "efficientnet_lite0.safetensors"
    for m in records:
        assert (m["task"], m["data"], m["backbone"], m["freeze_blocks"]) == ("fmatrix", "sample", "efficientnet_lite0", 4)
        if m["weights"]["pretrained"]:
            assert m["weights"]["file"] == str(weights.resolve()) and m["weights"]["sha256"] == sha256_of(weights)
        else:
            assert m["weights"]["file"] is None and m["weights"]["sha256"] is None
    assert sorted((m["weights"]["pretrained"], m["n_train"]) for m in records) == [
        (False, 16), (False, 32), (True, 16), (True, 32)]

    out = tmp_path / "results"
    r = subprocess.run([sys.executable, "-m", "geo_transfer.results", str(sweep), "--out", str(out)],
                       capture_output=True, text=True, env=_env(tmp_path), timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "4 completed, 0 failed" in r.stdout
    runs = pd.read_csv(out / "runs.csv")
    assert sorted(runs["pretrained"].tolist()) == [False, False, True, True]
    figures = sorted(p.name for p in out.glob("init_*.png"))
    assert any("sed" in name for name in figures), sorted(p.name for p in out.iterdir())


FMATRIX = ["task=fmatrix", "data.batch_size=4", "data.num_workers=0", "trainer=cpu", "logger=none",
           "trainer.enable_progress_bar=false", "+trainer.limit_val_batches=1", "panel_pairs=0",
           "budget.stopping=none"]  # short runs: no stopping rule, no not-learning retry
SAMPLE = ["data=sample", "++data.scene.train_scenes=16", "++data.scene.val_scenes=4", "++data.scene.test_scenes=4"]


def _kitti(shared_data):
    return ["data=kitti", f"data.root={shared_data / 'kitti_odometry'}", "data.train_sequences=[01]",
            "data.val_sequences=[01]", "data.test_sequences=[01]", "data.frame_range=[0,21]", "data.val_size=4",
            "data.test_size=4"]


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.parametrize("source, target", [("sample", "kitti"), ("kitti", "sample")])
def test_cross_domain_with_real_weights(shared_data, tmp_path, source, target):
    """Train on one dataset with pretrained EfficientNet-Lite0, then test zero-shot and after head-only
    fine-tuning on the other (planar scenes <-> the KITTI slice)."""
    data = {"sample": SAMPLE, "kitti": _kitti(shared_data)}
    src = train(compose([*FMATRIX, *data[source], *LITE, "data.n=4", "trainer.max_steps=2",
                         "trainer.val_check_interval=2"], tmp_path / "source"))
    assert src["weights"]["pretrained"] is True and src["weights"]["sha256"]
    best = src["checkpoint"]
    target_args = ["experiment=cross_domain", *FMATRIX, *data[target], f"init_ckpt={best}", "data.n=4"]

    zero = train(compose([*target_args, "zero_shot=true"], tmp_path / "zero"))
    assert (zero["source"], zero["data"], zero["backbone"], zero["zero_shot"]) == (source, target,
                                                                                   "efficientnet_lite0", True)
    # the network came from the source checkpoint, never from a fresh (pretrained or random) backbone
    assert zero["weights"]["file"] == str(best) and zero["weights"]["sha256"] == sha256_of(best)
    assert zero["test"]["sed"] > 0

    tuned = train(compose([*target_args, "zero_shot=false", "budget.epochs=1"], tmp_path / "tuned"))
    assert (tuned["source"], tuned["finetune"], tuned["zero_shot"]) == (source, "head", False)
    assert 0 < tuned["params"]["trainable"] < tuned["params"]["total"]
    assert tuned["test"]["sed"] > 0 and tuned["baselines"]

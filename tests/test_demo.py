"""The demo (`make demo`): pretrained vs random-init EfficientNet-Lite0 on the rigid task, one comparison table."""

import json
import os
import subprocess
import sys

import pytest
import yaml

from geo_transfer.demo import DemoError, demo_table
from geo_transfer.models.backbones import sha256_of

from conftest import CONF_DIR, ROOT


def _record(pretrained: bool, shift: float, angle: float, **changes) -> dict:
    """A metrics.json as train() writes it, with the fields the table reads."""
    return {"task": "rigid", "data": "sample", "pairing": None, "backbone": "efficientnet_lite0", "family": "cnn",
            "n_train": 288, "split": 0, "seed": 0, "freeze_blocks": 4, "frozen": False, "finetune": "full",
            "encoder": {"inputs": "both", "features": "conv"},
            "params": {"backbone": 4652008, "trainable": 17803235, "total": 18057219},
            "weights": {"pretrained": pretrained, "file": "w.safetensors" if pretrained else None,
                        "sha256": "ab" if pretrained else None},
            "test": {"loss": 1.0, "shift_l2_px": shift, "angle_mae_deg": angle},
            "baselines": {"zero": {"shift_l2_px": 20.0, "angle_mae_deg": 16.0}}, "wall_time_s": 1.0, **changes}


def _sweep(tmp_path, *records):
    for i, r in enumerate(records):
        (tmp_path / f"job{i}").mkdir()
        (tmp_path / f"job{i}" / "metrics.json").write_text(json.dumps(r))
    return tmp_path


def test_table_rows_and_ratios(tmp_path):
    table = demo_table(_sweep(tmp_path, _record(True, 10.0, 4.0), _record(False, 18.0, 16.0)))
    lines = table.splitlines()
    assert "| zero transform (baseline) | 20.00 | 1.00 | 16.00 | 1.00 |" in lines
    assert "| random init | 18.00 | 0.90 | 16.00 | 1.00 |" in lines
    assert "| pretrained (ImageNet) | 10.00 | 0.50 | 4.00 | 0.25 |" in lines
    assert "pretrained / random init: shift error 0.56, angle error 0.25  (below 1: pretrained is better)" in lines
    assert "stem + 4 stages frozen, 288 training pairs, seed 0" in lines[0]


@pytest.mark.parametrize("changes, match", [
    ({"freeze_blocks": 2}, r"freeze_blocks \(4 vs 2\)"),
    ({"seed": 1}, r"seed \(0 vs 1\)"),
    ({"baselines": {"zero": {"shift_l2_px": 21.0, "angle_mae_deg": 16.0}}}, "zero_shift_l2_px"),
])
def test_runs_that_differ_in_more_than_the_init_are_refused(tmp_path, changes, match):
    with pytest.raises(DemoError, match=match):
        demo_table(_sweep(tmp_path, _record(True, 10.0, 4.0), _record(False, 18.0, 16.0, **changes)))


def test_a_failed_run_is_reported_not_tabled(tmp_path):
    _sweep(tmp_path, _record(True, 10.0, 4.0))
    (tmp_path / "job1").mkdir()
    (tmp_path / "job1" / "failed.json").write_text(json.dumps({"exception": "RuntimeError: out of memory"}))
    with pytest.raises(DemoError, match="(?s)1 failed.*out of memory"):
        demo_table(tmp_path)
    (tmp_path / "job1" / "failed.json").unlink()
    with pytest.raises(DemoError, match="one pretrained and one random-init run, found 1 and 0"):
        demo_table(tmp_path)


def test_demo_config_sweeps_only_the_init():
    cfg = yaml.safe_load((CONF_DIR / "experiment" / "demo.yaml").read_text())
    assert cfg["hydra"]["mode"] == "MULTIRUN"
    assert cfg["hydra"]["sweeper"]["params"] == {"backbone.pretrained": "true,false"}
    assert cfg["hydra"]["callbacks"]["demo_table"]["_target_"] == "geo_transfer.demo.DemoTable"
    # the settings the comparison relies on are written in the demo itself, not taken from defaults
    assert cfg["data"]["outside"] and cfg["data"]["jitter"] and cfg["task"]["monitor"] and cfg["test"]["ckpt"]
    assert cfg["backbone"]["freeze_blocks"] == 4 and cfg["seed"] == 0


@pytest.mark.slow
def test_make_demo_prints_the_table_and_records_the_weights(tmp_path):
    env = dict(os.environ, HF_HUB_OFFLINE="1", GEO_TRANSFER_CACHE=str(tmp_path / "cache"),
               GEO_TRANSFER_WEIGHTS=str(tmp_path / "weights"))
    sweep = tmp_path / "demo"
    r = subprocess.run([sys.executable, str(ROOT / "train.py"), "experiment=demo", f"hydra.sweep.dir={sweep}"],
                       capture_output=True, text=True, env=env, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    table = (sweep / "table.md").read_text()
    assert table.strip() in r.stdout
    pre = json.loads((sweep / "pretrained=True" / "metrics.json").read_text())
    rnd = json.loads((sweep / "pretrained=False" / "metrics.json").read_text())
    weights = tmp_path / "weights" / "efficientnet_lite0.safetensors"
    assert pre["weights"]["pretrained"] is True and pre["weights"]["sha256"] == sha256_of(weights)
    assert rnd["weights"] == {"pretrained": False, "file": None, "sha256": None}
    zero = pre["baselines"]["zero"]
    assert f"| pretrained (ImageNet) | {pre['test']['shift_l2_px']:.2f} | " in table
    assert f"| random init | {rnd['test']['shift_l2_px']:.2f} | " in table
    assert f"| zero transform (baseline) | {zero['shift_l2_px']:.2f} | 1.00 |" in table


def test_the_callback_ends_a_sweep_whose_directory_is_gone_with_one_error_line(tmp_path, capsys):
    from omegaconf import OmegaConf

    from geo_transfer.demo import DemoTable

    gone = tmp_path / "gone"
    with pytest.raises(SystemExit) as exit_:
        DemoTable().on_multirun_end(OmegaConf.create({"hydra": {"sweep": {"dir": str(gone)}}}))
    assert exit_.value.code == 2
    assert f"sweep directory {gone} does not exist" in capsys.readouterr().err

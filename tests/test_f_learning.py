"""The F model learns geometry: the overfit check on planar scenes and on the KITTI slice (docs/f_learning.md).

Trained on 8 pairs and scored on those 8 pairs, the pose recovered from the predicted F must be near the GT
floor (and, on the planar scenes, below the constant F's on the same pairs). Slow: 300 training steps each.
"""

from __future__ import annotations

import importlib.util
import json

import pytest

from conftest import ROOT


@pytest.fixture(scope="module")
def f_learning():
    """``benchmarks/f_learning.py`` as a module (loaded by the slow tests only, not at collection)."""
    spec = importlib.util.spec_from_file_location("f_learning", ROOT / "benchmarks" / "f_learning.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


KITTI = ["data=kitti", "data.pairing=sequential", "data.train_sequences=[01]", "data.val_sequences=[01]",
         "data.test_sequences=[01]", "data.frame_range=[0,21]"]


#: Largest training-pair pose errors (degrees) the overfit check accepts after :data:`OVERFIT_STEPS` steps (measured:
#: planar 0.47° / 0.08°, KITTI 0.35° / 0.02°; docs/f_learning.md).
OVERFIT_ROT_DEG, OVERFIT_T_DEG = 1.0, 1.0
OVERFIT_STEPS = 300


def check_overfit(rows: list[dict], refs: dict, beat_constant: bool) -> None:
    first, last, constant = rows[0], rows[-1], refs["constant"]
    assert last["step"] == OVERFIT_STEPS
    assert last["rot_err_deg"] < OVERFIT_ROT_DEG and last["t_err_deg"] < OVERFIT_T_DEG, last
    assert last["sed"] < first["sed"] / 10, (first, last)
    if beat_constant:
        assert all(last[k] < constant[k] for k in ("sed", "rot_err_deg", "t_err_deg")), (last, constant)


@pytest.mark.slow
def test_overfit_planar_scenes(f_learning, tmp_path, monkeypatch):
    monkeypatch.setenv("GEO_TRANSFER_CACHE", str(tmp_path / "cache"))
    rows, refs = f_learning.overfit(["data=sample", "++data.scene.train_scenes=8", "++data.scene.val_scenes=4",
                                     "++data.scene.test_scenes=4"], n=8, steps=OVERFIT_STEPS, every=OVERFIT_STEPS)
    check_overfit(rows, refs, beat_constant=True)


@pytest.mark.slow
@pytest.mark.realdata
def test_overfit_kitti_sequential(f_learning, shared_data, tmp_path, monkeypatch):
    monkeypatch.setenv("GEO_TRANSFER_CACHE", str(tmp_path / "cache"))
    rows, refs = f_learning.overfit([*KITTI, f"data.root={shared_data / 'kitti_odometry'}"], n=8,
                                    steps=OVERFIT_STEPS, every=OVERFIT_STEPS)
    # 8 consecutive frames of a car driving straight: the constant F of these pairs is itself near their GT
    check_overfit(rows, refs, beat_constant=False)


def test_a_fixed_backbone_trains_on_its_maps_computed_once(f_learning, tmp_path, monkeypatch):
    """With the backbone fixed and centre crops, the curve trains the encoder's convolutions and the head on the
    backbone's maps computed once: the model scored from those maps at step 0 is the model scored on the images
    (the same network, rebuilt from the same seed), and then it trains."""
    import lightning as L

    monkeypatch.setenv("GEO_TRANSFER_CACHE", str(tmp_path / "cache"))
    cfg = f_learning.compose_config(
        ["data=sample", "backbone=tiny_resnet", "finetune=head_conv", "++data.scene.crop=center", "data.n=8",
         "data.n_splits=1", "data.batch_size=4", "++data.scene.train_scenes=8", "++data.scene.val_scenes=2",
         "++data.scene.test_scenes=4"], out=tmp_path)
    original, calls = f_learning.train_and_score_cached, []

    def spy(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(f_learning, "train_and_score_cached", spy)
    rows, refs = f_learning.train_and_score(cfg, [0, 6], "test", log=lambda *_: None)
    assert calls == [1]

    L.seed_everything(cfg.seed, workers=True)
    dm = f_learning.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("fit")
    model = f_learning.build_module(cfg)
    on_images = f_learning.score(model.task, f_learning.pairs_loader(dm.test_set, 4), f_learning.model_predictor(model))
    for k in f_learning.REPORTED:
        assert rows[0][k] == pytest.approx(on_images[k], rel=1e-4, abs=1e-6), k
    assert rows[1]["step"] == 6 and 0 < rows[1]["train_loss"] < float("inf")
    assert rows[1]["rot_err_deg"] != rows[0]["rot_err_deg"]
    assert refs["gt"]["rot_err_deg"] < 1e-3


def test_maps_kept_between_runs_give_the_same_rows(f_learning, tmp_path, monkeypatch):
    """``curve --maps-cache DIR``: the first run writes the fixed backbone's maps there, the next run of the same
    backbone on the same pairs reads them back and trains to the same numbers; other pairs get maps of their own."""
    monkeypatch.setenv("GEO_TRANSFER_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(f_learning, "MAPS_CACHE", tmp_path / "maps")
    common = ["data=sample", "backbone=tiny_resnet", "finetune=head_conv", "++data.scene.crop=center",
              "data.n_splits=1", "data.batch_size=4", "++data.scene.train_scenes=8", "++data.scene.val_scenes=2",
              "++data.scene.test_scenes=4"]
    logs = []
    runs = [f_learning.train_and_score(f_learning.compose_config([*common, f"data.n={n}"], out=tmp_path), [0, 4],
                                       "test", log=logs.append)[0] for n in (8, 8, 4)]
    assert len(list((tmp_path / "maps").glob("maps_*.pt"))) == 2
    assert sum(" pairs read from " in line for line in logs) == 1
    strip = lambda rows: json.dumps([{k: v for k, v in r.items() if k != "wall_s"} for r in rows])  # noqa: E731  (NaN: equal as text)
    assert strip(runs[1]) == strip(runs[0]) and strip(runs[2]) != strip(runs[0])


def test_curve_rows_merge_by_run_and_list_the_constant_once_per_training_set(f_learning):
    """``curve --append``: a run measured again replaces its rows and its references; the table lists each
    reference once, the constant F once per training set (it is the mean of that set's F's)."""
    m = {k: 1.0 for k in f_learning.REPORTED}
    refs = lambda c: {"constant": {**m, "sed": c}, "gt": {**m, "sed": 0.0}}  # noqa: E731
    a = f_learning.curve_rows("a, n=8", "tiny_resnet", 8, [{"step": 0, **m}, {"step": 5, **m}], refs(10.0), "n=8 of 8")
    b = f_learning.curve_rows("b, n=16", "tiny_resnet", 16, [{"step": 0, **m}], refs(20.0), "n=16 of 16")
    a2 = f_learning.curve_rows("a, n=8", "tiny_resnet", 8, [{"step": 0, **m}], refs(30.0), "n=8 of 8")
    rows = f_learning.merge_rows(f_learning.merge_rows(a, b), a2)
    assert [(r["run"], r["step"]) for r in rows if r["step"] is not None] == [("b, n=16", 0), ("a, n=8", 0)]
    assert sorted(r["sed"] for r in rows if r["run"] == "constant") == [20.0, 30.0]
    import pandas as pd

    table = f_learning.curve_table(pd.DataFrame(rows))
    assert table.count("constant F (train n=16 of 16)") == 1 and table.count("constant F (train n=8 of 8)") == 1
    assert "| 30 |" in table and "| 10 |" not in table
    assert table.count("GT floor") == 1


#: How far below each reference ``experiment=f_sanity``'s test errors must be, degrees (each reference's mean over
#: the 256 test pairs has a standard error of about 0.25° for the rotation and 1.3° for the translation).
SANITY_MARGIN_ROT_DEG, SANITY_MARGIN_T_DEG = 0.5, 3.0


def no_rotation_error_deg(cfg) -> float:
    """The test rotation error of predicting no rotation at all: the test pairs' mean rotation angle."""
    import torch
    from hydra.utils import instantiate

    from geo_transfer.geometry.pose import rotation_error_deg

    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    R = torch.stack([torch.as_tensor(dm.test_set[i]["R"]) for i in range(len(dm.test_set))]).double()
    return float(rotation_error_deg(torch.eye(3, dtype=torch.float64).expand_as(R), R).mean())


@pytest.mark.slow
def test_f_sanity_beats_the_constant_f_and_no_rotation_on_new_scenes(tmp_path, monkeypatch, capsys):
    """``python train.py experiment=f_sanity``: the test pose beats the constant F's and the uninformed "no
    rotation" on 256 scenes it never saw, in rotation and translation (docs/f_learning.md, "f_sanity")."""
    from conftest import compose, run_main

    run = tmp_path / "run"
    code, err = run_main("train.py", ["experiment=f_sanity"], run, monkeypatch, capsys)
    assert code == 0, err[-3000:]
    m = json.loads((run / "metrics.json").read_text())
    test, constant = m["test"], m["baselines"]["constant"]
    no_rotation = no_rotation_error_deg(compose(["experiment=f_sanity"], tmp_path / "data"))
    with capsys.disabled():
        print(f"\nf_sanity test: rot {test['rot_err_deg']:.3f} t {test['t_err_deg']:.3f} sed {test['sed']:.1f} "
              f"auc@10 {test['pose_auc@10']:.4f}; constant F: rot {constant['rot_err_deg']:.3f} "
              f"t {constant['t_err_deg']:.3f} sed {constant['sed']:.1f}; no rotation: {no_rotation:.3f}; "
              f"wall {m['wall_time_s']:.0f} s")
    assert test["rot_err_deg"] < min(constant["rot_err_deg"], no_rotation) - SANITY_MARGIN_ROT_DEG
    assert test["t_err_deg"] < constant["t_err_deg"] - SANITY_MARGIN_T_DEG
    assert test["sed"] < constant["sed"]

"""Bad input: a clear message naming what is wrong, a non-zero exit, no run left looking complete."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hydra.utils import get_class

from geo_transfer.data.flyingthings import sceneflow_io
from geo_transfer.data.kitti import kitti_io
from geo_transfer.data.kitti.kitti_io import sequence_name
from geo_transfer.data.pairs import correspondences, images, view_pairs
from geo_transfer.data.pairs.subsets import subset_windows
from geo_transfer.data.planar import planar_scenes
from geo_transfer.data.sample import photos
from geo_transfer.errors import ConfigError, DataError, DataKeyError, DataNotFoundError, GeoTransferError
from geo_transfer.models.backbones import WeightsNotFoundError, create_backbone
from geo_transfer.models.tasks import make_task
from geo_transfer.results.collect import collect_runs
from geo_transfer.run.stored_config import CONFIG_KEY, load_checkpoint
from geo_transfer.run.training import train

from conftest import FAST_COMMON, FAST_RIGID, ROOT, compose, run_main, run_module_main


def _fails(overrides, tmp_path, exc, match):
    cfg = compose(overrides, tmp_path)
    with pytest.raises(exc, match=match):
        train(cfg)
    run = tmp_path / "run"
    assert not (run / "metrics.json").exists()
    assert "exception" in (run / "failed.json").read_text()
    assert not (run / "checkpoints").exists()


def test_missing_data_root(tmp_path):
    _fails(["task=rigid", "data=imagenette", *FAST_COMMON, f"data.root={tmp_path}/nowhere"], tmp_path, FileNotFoundError,
           r"data.root=.*nowhere does not exist; expected <root>/\{train,val\}/<wnid>/\*.JPEG")


def test_data_root_without_the_layout(tmp_path):
    (tmp_path / "flat").mkdir()
    _fails(["task=rigid", "data=imagenette", *FAST_COMMON, f"data.root={tmp_path}/flat"], tmp_path, FileNotFoundError,
           r"has no train/ and val/ folders")


def _imagenette(tmp_path):
    """A small imagenette2-layout folder: four copies of one photo in train/ and val/ of one class."""
    import cv2
    from skimage.data import astronaut

    root = tmp_path / "imagenette2"
    for split in ("train", "val"):
        d = root / split / "n01440764"
        d.mkdir(parents=True)
        for i in range(4):
            cv2.imwrite(str(d / f"ok{i}.JPEG"), astronaut()[..., ::-1])
    return root


def test_unreadable_image_is_named(tmp_path):
    root = _imagenette(tmp_path)
    (root / "train" / "n01440764" / "broken.JPEG").write_bytes(b"not a jpeg at all")
    _fails(["task=rigid", "data=imagenette", *FAST_COMMON, f"data.root={root}", "data.val_size=2"], tmp_path, ValueError,
           r"cannot read the image header of .*broken\.JPEG")  # by the data check, before any cache


def test_n_larger_than_available(tmp_path):
    _fails([*FAST_RIGID, "data.n=100000"], tmp_path, ValueError, r"data.n=100000 is larger than the \d+ training pairs")


def test_unknown_mode_lists_choices(tmp_path):
    _fails([*FAST_RIGID, "encoder.inputs=sum"], tmp_path, ValueError, r"encoder\.inputs=.sum.: expected one of both, transformed, both_hadamard, hadamard, correlation")


def test_cls_features_with_a_cnn(tmp_path):
    _fails([*FAST_RIGID, "encoder.features=cls"], tmp_path, ValueError, r"encoder.features=cls needs a ViT.*tiny_resnet")


def test_pretrained_weights_missing_offline(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    _fails([*FAST_RIGID, "backbone.pretrained=true"], tmp_path, WeightsNotFoundError, r"tiny_resnet.*make weights")


def _run(argv, tmp_path):
    """``python <argv>`` in a fresh interpreter, offline, with its cache under ``tmp_path``."""
    env = dict(os.environ, HF_HUB_OFFLINE="1", GEO_TRANSFER_CACHE=str(tmp_path / "cache"))
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)


def _cli(args, tmp_path):
    return _run([str(ROOT / "train.py"), *args, f"hydra.run.dir={tmp_path}/run"], tmp_path)


def test_cli_exits_non_zero_with_one_clear_line(tmp_path):
    r = _cli([*FAST_RIGID, "data.n=100000"], tmp_path)
    assert r.returncode == 2
    assert "error: data.n=100000 is larger than the" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "run" / "metrics.json").exists() and (tmp_path / "run" / "failed.json").exists()


def test_cli_unknown_backbone_lists_choices(tmp_path, monkeypatch, capsys):
    code, err = run_main("train.py", ["backbone=resnet9000"], tmp_path / "run", monkeypatch, capsys)
    assert code != 0
    assert "Could not find 'backbone/resnet9000'" in err and "dino_vitb16" in err


# --- the command line, run in this process: exit code, one error line, no metrics.json -----------------------

TINY_RUN = [*FAST_RIGID, "encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0", "data.n=8",
            "trainer.max_steps=2", "trainer.val_check_interval=2", "+trainer.limit_val_batches=1", "test.baselines=false"]


def _refused(result, pattern, run_dir):
    code, err = result
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2, err[-3000:]
    assert len(lines) == 1 and re.search(pattern, lines[0]), err[-3000:]
    assert "Traceback" not in err
    assert not (run_dir / "metrics.json").exists()
    return lines[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished tiny run (best.ckpt and last.ckpt at step 2, metrics.json), trained once for this module."""
    tmp = tmp_path_factory.mktemp("trained")
    train(compose(TINY_RUN, tmp))
    return tmp / "run"


def _copy_run(trained, tmp_path, finished=True):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(trained, run)
    if not finished:
        (run / "metrics.json").unlink()
    return run


@pytest.mark.parametrize("fmt", ["JPEG", "png"])
def test_truncated_image_is_named(tmp_path, monkeypatch, capsys, fmt):
    # OpenCV decodes a JPEG cut to a third of its bytes with only a warning (its lower part gray).
    import cv2
    from skimage.data import astronaut

    root = _imagenette(tmp_path)
    cut = root / "train" / "n01440764" / f"cut.{fmt}"
    cv2.imwrite(str(cut), astronaut()[..., ::-1])
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 3])
    assert cv2.imread(str(cut)) is not None or fmt == "png"  # the silent case this test is about
    run = tmp_path / "run"
    _refused(run_main("train.py", ["task=rigid", "data=imagenette", *FAST_COMMON, f"data.root={root}", "data.val_size=2"],
                   run, monkeypatch, capsys), rf"cannot decode image .*cut\.{fmt}", run)
    assert "cut" in json.loads((run / "failed.json").read_text())["exception"]


@pytest.mark.parametrize("override, key", [("data.max_angle_deg=45", "max_angle_deg"),
                                           ("data.max_shift_px=16", "max_shift_px")])
def test_data_and_task_ranges_must_agree(tmp_path, monkeypatch, capsys, override, key):
    run = tmp_path / "run"
    _refused(run_main("train.py", [*TINY_RUN, override], run, monkeypatch, capsys),
             rf"data\.{key}=\d+ disagrees with task\.{key}=\d+.*set task\.{key}=", run)


def test_task_range_moves_the_data_range(tmp_path):
    cfg = compose([*TINY_RUN, "task.max_angle_deg=45"], tmp_path)
    assert cfg.data.max_angle_deg == 45  # one key: the data configs follow the task's


def test_resume_with_changed_config_is_refused(trained, tmp_path, monkeypatch, capsys):
    run = _copy_run(trained, tmp_path, finished=False)
    line = _refused(run_main("train.py", [*TINY_RUN, "resume=true", "optim.lr=0.001", "data.batch_size=2"], run,
                          monkeypatch, capsys), r"resume=true would continue .*last\.ckpt.*force=true", run)
    assert "optim.lr: 0.0001 -> 0.001" in line and "data.batch_size: 4 -> 2" in line
    assert "data.num_workers" not in line  # settings that do not change the result are not compared
    # the same settings resume (a change to the display only is fine)
    code, err = run_main("train.py", [*TINY_RUN, "resume=true", "data.num_workers=0"], run, monkeypatch, capsys)
    assert code == 0, err[-3000:]
    assert "resuming from" in (run / "train.log").read_text() and (run / "metrics.json").is_file()


def test_finished_run_reused_with_another_config_is_refused(trained, tmp_path, monkeypatch, capsys):
    run = _copy_run(trained, tmp_path)
    before = (run / "metrics.json").read_text()
    (run / ".hydra").mkdir(exist_ok=True)  # the finished run's record, as Hydra wrote it
    for name in ("config.yaml", "hydra.yaml", "overrides.yaml"):
        (run / ".hydra" / name).write_text(f"# the finished run's {name}\n")
    hydra_before = {p.name: p.read_text() for p in (run / ".hydra").glob("*.yaml")}
    code, err = run_main("train.py", [*TINY_RUN, "data.n=4"], run, monkeypatch, capsys)
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err[-3000:]
    assert f"{run} already holds the result of another config (data.n: 8 -> 4)" in lines[0]
    assert "force=true" in lines[0]
    assert (run / "metrics.json").read_text() == before and not (run / "failed.json").exists()
    # .hydra/ still describes the run that wrote metrics.json, not the refused command
    assert {p.name: p.read_text() for p in (run / ".hydra").glob("*.yaml")} == hydra_before
    code, err = run_main("train.py", TINY_RUN, run, monkeypatch, capsys)  # the same config: skipped
    assert code == 0 and "skipped" in (run / "train.log").read_text(), err[-3000:]
    assert (run / "metrics.json").read_text() == before


def test_evaluate_data_overrides_apply_on_top_of_the_checkpoint(trained, tmp_path, monkeypatch, capsys):
    best = trained / "checkpoints" / "best.ckpt"
    run = tmp_path / "eval"
    code, err = run_main("evaluate.py", [f"ckpt_path={best}", "trainer=cpu", "logger=none", "data.num_workers=0",
                                      "test.baselines=false"], run, monkeypatch, capsys)
    assert code == 0, err[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())
    assert (metrics["data"], metrics["n_train"]) == ("sample", 8)  # the checkpoint's data, not Imagenette
    reference = json.loads((trained / "metrics.json").read_text())["test"]
    assert metrics["test"] == pytest.approx(reference, rel=1e-5)


def test_evaluation_config_merges_data_overrides(trained, tmp_path):
    from geo_transfer.run.stored_config import evaluation_config

    best = trained / "checkpoints" / "best.ckpt"
    cfg = compose([f"ckpt_path={best}", "data.num_workers=3", "data.batch_size=2"], tmp_path, config_name="eval")
    out = evaluation_config(cfg, [f"ckpt_path={best}", "data.num_workers=3", "data.batch_size=2"])
    assert get_class(out.data._target_).__name__ == "SampleDataModule"
    assert out.data.tile_stride == 128 and out.data.n == 8
    assert (out.data.num_workers, out.data.batch_size) == (3, 2)
    switched = evaluation_config(compose([f"ckpt_path={best}", "data=kitti"], tmp_path, config_name="eval"),
                                 [f"ckpt_path={best}", "data=kitti"])
    assert switched.data._target_.endswith("KittiDataModule")


def test_added_key_with_a_typo_is_refused(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    _refused(run_main("train.py", [*TINY_RUN, "+optim.backbone_lrr=0.5"], run, monkeypatch, capsys),
             r"\+optim\.backbone_lrr=0\.5 adds a key that nothing reads \(did you mean optim\.backbone_lr\?\)", run)
    _refused(run_main("train.py", [*TINY_RUN, "+trainer.limit_train_batchez=2"], run, monkeypatch, capsys),
             r"limit_train_batchez.*did you mean trainer\.limit_train_batches", run)


def test_zero_training_steps_are_refused(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    _refused(run_main("train.py", [*TINY_RUN, "trainer.max_steps=0"], run, monkeypatch, capsys),
             r"trainer\.max_steps=0 trains nothing.*zero_shot=true", run)


def test_damaged_checkpoints_are_named(trained, tmp_path, monkeypatch, capsys):
    best = (trained / "checkpoints" / "best.ckpt").read_bytes()
    cut, empty = tmp_path / "cut.ckpt", tmp_path / "empty.ckpt"
    cut.write_bytes(best[: len(best) // 2])
    empty.write_bytes(b"")
    run = tmp_path / "eval"
    for path, what in ((cut, "cannot be read, the file is truncated or damaged"), (empty, "the checkpoint file is empty")):
        _refused(run_main("evaluate.py", [f"ckpt_path={path}", "trainer=cpu", "logger=none"], run, monkeypatch, capsys),
                 rf"ckpt_path={re.escape(str(path))}: {what}", run)
    run = tmp_path / "run"
    _refused(run_main("train.py", [*TINY_RUN, f"init_ckpt={cut}"], run, monkeypatch, capsys),
             rf"init_ckpt={re.escape(str(cut))}: cannot be read", run)


def test_damaged_last_checkpoint_falls_back_or_says_how_to_restart(trained, tmp_path, monkeypatch, capsys):
    run = _copy_run(trained, tmp_path, finished=False)
    last = run / "checkpoints" / "last.ckpt"
    last.write_bytes(last.read_bytes()[:1000])
    code, err = run_main("train.py", [*TINY_RUN, "resume=true"], run, monkeypatch, capsys)
    assert code == 0, err[-3000:]
    log = (run / "train.log").read_text()
    assert "resuming from best.ckpt instead of the damaged last.ckpt" in log and (run / "metrics.json").is_file()
    # nothing left to resume from: one line that names the file and the way out
    other = _copy_run(trained, tmp_path / "other", finished=False)
    for p in (other / "checkpoints").glob("*.ckpt"):
        p.write_bytes(b"")
    _refused(run_main("train.py", [*TINY_RUN, "resume=true"], other, monkeypatch, capsys),
             r"resume=.*last\.ckpt: the checkpoint file is empty.*no other checkpoint .* force=true", other)
    code, err = run_main("train.py", [*TINY_RUN, "resume=true", "force=true"], other, monkeypatch, capsys)
    assert code == 0 and (other / "metrics.json").is_file(), err[-3000:]


def test_truncated_image_cache_is_rebuilt(tmp_path, caplog):
    import numpy as np

    from geo_transfer.data.pairs.images import build_image_array

    rng = np.random.default_rng(0)
    pictures = [rng.integers(0, 256, (40, 50, 3), dtype=np.uint8) for _ in range(3)]
    loaders, names = [lambda p=p: p for p in pictures], ["a", "b", "c"]
    fresh = np.array(build_image_array(loaders, names, 32, None, "t"))
    build_image_array(loaders, names, 32, tmp_path, "t")
    (cache,) = tmp_path.glob("t-*.npy")
    cache.write_bytes(cache.read_bytes()[: cache.stat().st_size // 2])
    with caplog.at_level("WARNING"):
        again = build_image_array(loaders, names, 32, tmp_path, "t")
    assert "unreadable image cache" in caplog.text and str(cache) in caplog.text
    assert np.array_equal(again, fresh) and cache.stat().st_size > fresh.nbytes


def _sys_is_read_only() -> bool:
    try:
        Path("/sys/geo_transfer_probe").mkdir()
    except OSError:
        return True
    Path("/sys/geo_transfer_probe").rmdir()
    return False


@pytest.mark.skipif(not _sys_is_read_only(), reason="needs a directory this user cannot write (/sys)")
def test_unwritable_run_or_cache_directory_is_named(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    _refused(run_main("train.py", [*TINY_RUN, "data.cache_dir=/sys/geo_transfer_cache"], run, monkeypatch, capsys),
             r"data\.cache_dir=/sys/geo_transfer_cache cannot be written", run)
    _refused(run_main("train.py", TINY_RUN, Path("/sys/geo_transfer_run"), monkeypatch, capsys),
             r"hydra\.run\.dir=/sys/geo_transfer_run cannot be written", Path("/sys/geo_transfer_run"))


@pytest.mark.parametrize("override, pattern", [
    ("data.n=2.5", r"data\.n=2\.5: expected a positive integer or null \(null: the whole split\)"),
    ("data.n=abc", r"data\.n='abc': expected a positive integer"),
    ("optim.lr=nan", r"optim\.lr=nan: expected a number in \(0, 1\]"),
    ("optim.lr=-1e-4", r"optim\.lr=-0\.0001: expected a number in \(0, 1\]"),
    ("task=fmatrix data=imagenette", r"task=fmatrix cannot use data=imagenette: it makes rigid pairs only; use .*data=kitti"),
])
def test_bad_values_are_named_before_any_data_is_read(tmp_path, monkeypatch, capsys, override, pattern):
    run = tmp_path / "run"
    args = [*FAST_COMMON, *override.split()] if override.startswith("task=") else [*TINY_RUN, override]
    _refused(run_main("train.py", args, run, monkeypatch, capsys), pattern, run)
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())  # nothing was read


def test_a_bug_shows_its_traceback_and_does_not_exit_2(tmp_path, monkeypatch, capsys):
    # Only the project's own error type is a user error; a KeyError deep in the code is a bug to see.
    from geo_transfer.run import prepare

    def bug(cfg):
        raise KeyError("F")

    monkeypatch.setattr(prepare, "check_required", bug)
    run = tmp_path / "run"
    code, err = run_main("train.py", TINY_RUN, run, monkeypatch, capsys)
    assert code == 1 and "Traceback (most recent call last)" in err and "KeyError: 'F'" in err, err[-3000:]
    assert not any(line.startswith("error:") for line in err.splitlines())
    assert not (run / "metrics.json").exists()
    assert json.loads((run / "failed.json").read_text())["exception"] == "KeyError: 'F'"


def test_pickled_checkpoint_gets_a_project_message(tmp_path, monkeypatch, capsys):
    import argparse

    import torch

    path = tmp_path / "pickled.ckpt"
    torch.save({"geo_transfer_config": {}, "state_dict": {}, "args": argparse.Namespace(lr=1)}, path)
    run = tmp_path / "eval"
    line = _refused(run_main("evaluate.py", [f"ckpt_path={path}", "trainer=cpu", "logger=none"], run, monkeypatch, capsys),
                    rf"ckpt_path={re.escape(str(path))}: refused, the file holds pickled Python objects", run)
    assert "weights_only=False" not in line


def test_runs_sharing_a_cache_keep_each_others_entries(tmp_path):
    import numpy as np

    from geo_transfer.data.pairs.correspondences import CorrespondenceCache, CorrespondenceConfig

    def points(seed):
        rng = np.random.default_rng(seed)
        return rng.random((5, 2), dtype=np.float32), rng.random((5, 2), dtype=np.float32)

    cfg = CorrespondenceConfig()
    a, b = (CorrespondenceCache(tmp_path, "kitti", cfg, 256) for _ in range(2))
    a._entries("00")["pair-a"] = points(1)
    b._entries("00")["pair-b"] = points(2)  # b read the (empty) file before a wrote
    a._write("00")
    b._write("00")
    merged = CorrespondenceCache(tmp_path, "kitti", cfg, 256)._entries("00")
    assert set(merged) == {"pair-a", "pair-b"}
    assert np.array_equal(merged["pair-a"][0], points(1)[0]) and np.array_equal(merged["pair-b"][1], points(2)[1])


def test_interrupted_checkpoint_write_leaves_no_temporary_file(trained, tmp_path, monkeypatch):
    import torch

    from geo_transfer.run import checkpoints, resume

    ck = tmp_path / "checkpoints"
    ck.mkdir()
    io = checkpoints.AtomicCheckpointIO()

    def killed_mid_write(checkpoint, f):
        f.write(b"trunc")
        raise OSError("disk full")

    monkeypatch.setattr(checkpoints.torch, "save", killed_mid_write)
    with pytest.raises(OSError, match="disk full"):
        io.save_checkpoint({"step": torch.tensor(1)}, ck / "last.ckpt")
    assert not list(ck.iterdir())
    # one left by a SIGKILL (nothing to catch it) is removed when the run starts again
    run = _copy_run(trained, tmp_path / "again", finished=False)
    stray = run / "checkpoints" / ".last.ckpt.99999.tmp"
    stray.write_bytes(b"trunc")
    plan = resume.prepare_run(run, run / "checkpoints", resume=True)
    assert plan.resume_from == run / "checkpoints" / "last.ckpt" and not stray.exists()


# --- bad compositions: train.py in a subprocess exits 2 with one line, before any data is read -------------------

@pytest.mark.parametrize("task, override, pattern", [
    ("rigid", "data.crop_size=192",
     r"data\.crop_size=192 is not the input size 224 of backbone=tiny_resnet .*set data\.crop_size=224"),
    ("rigid", "data.max_angle_deg=45", r"data\.max_angle_deg=45 disagrees with task\.max_angle_deg=30.*set task\."),
    ("fmatrix", None, r"task=fmatrix cannot use data=imagenette: it makes rigid pairs only"),
    ("rigid", "+optim.backbone_lrr=0.5",
     r"\+optim\.backbone_lrr=0\.5 adds a key that nothing reads \(did you mean optim\.backbone_lr\?\)"),
], ids=["crop_size", "ranges", "task_data", "added_key_typo"])
def test_bad_composition_exits_2_before_any_data_is_read(tmp_path, task, override, pattern, monkeypatch, capsys):
    # data.root does not exist: a run that got as far as reading data would fail on that instead.
    # (In this process; test_cli_exits_non_zero_with_one_clear_line runs train.py in a fresh interpreter.)
    nowhere = tmp_path / "nowhere"
    code, err = run_main("train.py", [f"task={task}", "data=imagenette", *FAST_COMMON, f"data.root={nowhere}",
                                   *([override] if override else [])], tmp_path / "run", monkeypatch, capsys,
                      cache=tmp_path / "cache")
    _refused((code, err), pattern, tmp_path / "run")
    assert "does not exist" not in err and not nowhere.exists()
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())  # no image decoded


def test_backbone_input_size_is_a_knob_the_crop_follows(tmp_path):
    from geo_transfer.run import prepare

    cfg = compose([*FAST_RIGID, "backbone=tiny_vit", "backbone.img_size=160", "data.crop_size=160"], tmp_path)
    prepare.check_input_size(cfg)  # a ViT at another size, with the crop to match
    cfg = compose([*FAST_RIGID, "backbone=tiny_vit", "backbone.img_size=160"], tmp_path)
    with pytest.raises(ConfigError, match=r"data\.crop_size=224 is not the input size 160 of backbone=tiny_vit .*or backbone\.img_size=224"):
        prepare.check_input_size(cfg)


def test_evaluate_refuses_a_data_range_the_checkpoint_was_not_trained_for(trained, tmp_path, monkeypatch, capsys):
    best = trained / "checkpoints" / "best.ckpt"
    run = tmp_path / "eval"
    _refused(run_main("evaluate.py", [f"ckpt_path={best}", "trainer=cpu", "logger=none", "data.max_angle_deg=45"], run,
                   monkeypatch, capsys),
             r"data\.max_angle_deg=45 disagrees with task\.max_angle_deg=30.*task comes from ckpt_path=.*drop data\.", run)


def test_evaluate_refuses_a_model_override_the_checkpoint_would_overrule(trained, tmp_path):
    from geo_transfer.run.stored_config import evaluation_config

    best = trained / "checkpoints" / "best.ckpt"
    stored = load_checkpoint(best)[CONFIG_KEY]
    for override, key in (("task.max_angle_deg=45", "task.max_angle_deg"), ("backbone=tiny_vit", "backbone.name"),
                          ("seed=99", "seed")):
        args = [f"ckpt_path={best}", override]
        with pytest.raises(ConfigError, match=rf"{re.escape(key)}=\S+ cannot apply: .*whose {re.escape(key)} is "
                                              rf".*; drop {re.escape(override.split('=')[0])}$"):
            evaluation_config(compose(args, tmp_path, config_name="eval"), args)
    # the checkpoint's own values are harmless
    same = [f"ckpt_path={best}", f"task={stored['task']['name']}", f"backbone={stored['backbone']['name']}",
            f"task.max_angle_deg={stored['task']['max_angle_deg']}"]
    out = evaluation_config(compose(same, tmp_path, config_name="eval"), same)
    assert out.task.max_angle_deg == stored["task"]["max_angle_deg"]


# --- user errors of every area: the project's error type, one error line and exit 2 on every command line ------

F_RUN = ["task=fmatrix", *FAST_COMMON]
KITTI_00 = [*F_RUN, "data=kitti", "data.train_sequences=[00]", "data.val_sequences=[00]", "data.test_sequences=[00]"]


def _kitti_with(tmp_path, file: str, data: bytes):
    """A 12-frame synthetic KITTI sequence 00 (``make_kitti`` of test_data_kitti) whose ``file`` holds ``data``."""
    from test_data_kitti import make_kitti

    root = make_kitti(tmp_path / "kitti")
    (root / "sequences" / "00" / file).write_bytes(data)
    return root


@pytest.mark.parametrize("command, pattern", [
    (lambda t: ["train.py", *KITTI_00, f"data.root={t}/nowhere"],
     r"error: data\.root=.*nowhere does not exist; expected <root>/sequences/NN/"),
    (lambda t: ["train.py", *F_RUN, "data=flyingthings", f"data.root={t}/nowhere"],
     r"error: data\.root=.*nowhere does not exist; expected <root>/frames_<pass>/"),
    (lambda t: ["train.py", *KITTI_00, f"data.root={_kitti_with(t, 'calib.txt', b'P0: 1 2 3')}"],
     r"error: .*sequences/00/calib\.txt, line 1: expected 'NAME: 12 numbers'.*got 3 numbers"),
    (lambda t: ["train.py", *KITTI_00, f"data.root={_kitti_with(t, 'image_0/000000.png', b'not a png')}"],
     r"error: cannot read the image header of .*image_0/000000\.png"),
    (lambda t: ["train.py", *FAST_RIGID, "backbone.name=resnet9000"],
     r"error: unknown backbone 'resnet9000'; expected one of: .*dino_vitb16"),
    (lambda t: ["evaluate.py", "trainer=cpu", "logger=none", f"ckpt_path={t}/nowhere.ckpt"],
     r"error: ckpt_path=.*nowhere\.ckpt: checkpoint not found"),
    (lambda t: ["-m", "geo_transfer.results", f"{t}/nowhere", "--out", f"{t}/tables"],
     r"error: sweep directory .*nowhere does not exist"),
], ids=["kitti_root", "flyingthings_root", "calib_file", "image_file", "backbone_name", "ckpt_path", "results_dir"])
def test_user_error_exits_2_with_one_error_line(tmp_path, command, pattern, monkeypatch, capsys):
    """In this process, as the command line runs them (the scripts' ``__main__``; ``-m`` modules by name)."""
    argv = command(tmp_path)
    if argv[0].endswith(".py"):
        result = run_main(argv[0], argv[1:], tmp_path / "run", monkeypatch, capsys, cache=tmp_path / "cache")
    else:
        result = run_module_main(argv[1], argv[2:], monkeypatch, capsys)
    _refused(result, pattern, tmp_path / "run")


def _write(path, data: bytes):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("call, kind, pattern", [
    pytest.param(lambda t: kitti_io.read_kitti_calib(t / "calib.txt"), DataNotFoundError,
                 r"KITTI calibration file not found: .*calib\.txt", id="calib_missing"),
    pytest.param(lambda t: kitti_io.read_kitti_poses(_write(t / "00.txt", b"1 2 3\n")), DataError,
                 r"00\.txt, line 1: expected 12 numbers", id="poses_line"),
    pytest.param(lambda t: sceneflow_io.read_sceneflow_camera_data(_write(t / "c.txt", b"Frame x\n")), DataError,
                 r"c\.txt, line 1: expected 'Frame N' with an integer N", id="camera_data_line"),
    pytest.param(lambda t: sceneflow_io.CameraData(t / "c.txt", {6: {}})[9], DataKeyError,
                 r"c\.txt has no camera pose of frame 9; frames present: \[6\]", id="camera_data_frame"),
    pytest.param(lambda t: sceneflow_io.read_pfm(_write(t / "d.pfm", b"P6\n")), DataError, r"not a PFM file",
                 id="pfm_header"),
    pytest.param(lambda t: images.read_image(t / "a.png"), DataNotFoundError, r"image not found: .*a\.png",
                 id="image_missing"),
    pytest.param(lambda t: images.read_image_size(_write(t / "a.png", b"x")), DataError,
                 r"cannot read the image header of .*a\.png", id="image_header"),
    pytest.param(lambda t: images.read_gray(_write(t / "a.png", b"x")), DataError,
                 r"cannot decode image .*a\.png", id="image_decode"),
    pytest.param(lambda t: images.Jitter.from_config({"brightnes": 0.1}), ConfigError,
                 r"data\.jitter: unknown keys \['brightnes'\]", id="jitter_key"),
    pytest.param(lambda t: correspondences.CorrespondenceConfig.from_dict({"ratio": 2}), ConfigError,
                 r"data\.correspondences\.ratio=2: expected 0 < ratio <= 1", id="correspondences_ratio"),
    pytest.param(lambda t: planar_scenes.PlanarSceneConfig.from_dict({"crop": "top"}), ConfigError,
                 r"data\.scene\.crop='top'", id="scene_crop"),
    pytest.param(lambda t: view_pairs.frame_gaps("two"), ConfigError, r"data\.frame_gap='two'", id="frame_gap"),
    pytest.param(lambda t: sequence_name("seq0"), ConfigError, r"KITTI sequence 'seq0'",
                 id="kitti_sequence"),
    pytest.param(lambda t: subset_windows([[0, 1]], 1, 0, 0, "all"), ConfigError, r"data\.subset_mode='all'",
                 id="subset_mode"),
    pytest.param(lambda t: photos.load_photo("nonesuch"), ConfigError, r"unknown scikit-image photo 'nonesuch'",
                 id="photo_name"),
    pytest.param(lambda t: create_backbone("resnet9000", pretrained=False), ConfigError,
                 r"unknown backbone 'resnet9000'", id="backbone_name"),
    pytest.param(lambda t: make_task({"name": "homography"}), ConfigError, r"task='homography' is unknown",
                 id="task_name"),
    pytest.param(lambda t: collect_runs(t / "nowhere"), DataNotFoundError, r"sweep directory .*nowhere",
                 id="results_dir"),
])
def test_user_errors_are_the_project_error_type(tmp_path, call, kind, pattern):
    with pytest.raises(kind, match=pattern) as err:
        call(tmp_path)
    assert isinstance(err.value, GeoTransferError)
    if kind is DataNotFoundError:  # still what callers of a missing file catch
        assert isinstance(err.value, FileNotFoundError)
    if kind is DataKeyError:  # still a mapping's error, shown as written (not quoted as a KeyError is)
        assert isinstance(err.value, KeyError) and str(err.value).startswith(str(tmp_path))


def test_sweep_plan_exits_2_on_bad_input_only(monkeypatch, capsys):
    from geo_transfer.run import plan

    for bad, pattern in [("data.n=abc", r"error: data\.n='abc': expected a positive integer"),
                         ("experiment=nonesuch", r"error: In 'train': Could not find 'experiment/nonesuch'")]:
        assert plan.main(["plan", "experiment=kitti_grid", bad] if bad.startswith("data") else ["plan", bad]) == 2
        lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
        assert len(lines) == 1 and re.match(pattern, lines[0]), lines

    def bug(*args, **kwargs):
        raise KeyError("F")

    monkeypatch.setattr(plan, "plan", bug)
    with pytest.raises(KeyError, match="F"):  # a bug: its traceback, not an error line
        plan.main(["plan", "experiment=kitti_grid"])


def test_results_command_lets_a_bug_show_its_traceback(tmp_path, monkeypatch):
    import geo_transfer.results.__main__ as results_cli

    def bug(*args, **kwargs):
        raise KeyError("F")

    monkeypatch.setattr(results_cli, "collect_runs", bug)
    with pytest.raises(KeyError, match="F"):
        results_cli.main([str(tmp_path), "--out", str(tmp_path / "tables")])


"""Fault classes beside the fault sweep of ``tests/test_fault_sweep.py``, one fast test each: a command line Hydra
cannot compose, a sweep with failed jobs, a signal while SIFT matches a group, overrides that cannot take effect,
the files and inputs of a new user (weight file permissions, KITTI sequences as numbers), and a full disk at
the run record or a cache directory. Each ends the way docs/reliability.md says: one ``error:`` line and a
true exit status, nothing half-written, nothing finished thrown away."""

from __future__ import annotations

import re

import pytest
from test_bad_input import TINY_RUN, _refused

from conftest import run_main


def _error_line(result) -> tuple[int, str]:
    """``(exit code, the one error: line)`` of a command that stopped without a traceback."""
    code, err = result
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err[-3000:]
    return code, lines[0]


# --- a command line Hydra cannot compose ------------------------------------------------------------------------


@pytest.mark.parametrize("script", ["train.py", "evaluate.py"])
@pytest.mark.parametrize("override, pattern", [
    ("data.nn=32", r"^error: Could not override 'data\.nn'\. To append to your config use \+data\.nn=32$"),
    ("backbone=nope", r"^error: In '(train|eval)': Could not find 'backbone/nope'; Available options in 'backbone': "
                      r"clip_rn101, .*tiny_resnet, tiny_vit$"),
    ("data.frame_range=0,21", r"^error: Ambiguous value for argument 'data\.frame_range=0,21'; 1\. To use it as a "
                              r"list, use key=\[value1,value2\]; 2\. .*add --multirun to your command line$"),
])
def test_a_config_hydra_cannot_compose_is_one_error_line_and_status_2(script, override, pattern, tmp_path,
                                                                      monkeypatch, capsys):
    run = tmp_path / "run"
    code, line = _error_line(run_main(script, [override], run, monkeypatch, capsys))
    assert code == 2 and re.match(pattern, line), line
    assert not run.exists()


def test_sweeps_plan_gives_the_same_line(monkeypatch, capsys):
    from conftest import run_module_main

    code, line = _error_line(run_module_main("geo_transfer.run.sweeps", ["plan", "data.nn=32"], monkeypatch, capsys))
    assert (code, line) == (2, "error: Could not override 'data.nn'. To append to your config use +data.nn=32")


# --- a sweep with failed jobs -----------------------------------------------------------------------------------


def test_a_sweep_with_a_failed_job_runs_the_others_and_exits_non_zero_counting_it(tmp_path, monkeypatch, capsys):
    """``encoder.features=cls`` fails at once on a CNN, ``conv`` trains; the sweep goes on, then says how many
    failed (2: every failure was bad input)."""
    sweep = tmp_path / "sweep"
    args = ["-m", *TINY_RUN, "encoder.features=cls,conv", f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=${encoder.features}"]
    code, line = _error_line(run_main("train.py", args, tmp_path / "unused", monkeypatch, capsys))
    assert code == 2
    assert re.match(rf"^error: 1 of 2 jobs of the sweep in {sweep} failed, each with its failed\.json; the first, "
                    rf"{sweep}/cls: ConfigError: encoder\.features=cls needs a ViT", line), line
    assert (sweep / "conv" / "metrics.json").is_file()  # the job after the failed one ran
    assert (sweep / "cls" / "failed.json").is_file() and not (sweep / "cls" / "metrics.json").exists()


# --- the files and inputs of a new user -------------------------------------------------------------------------


def test_the_converted_weights_file_has_the_permissions_of_any_other_output(tmp_path):
    """safetensors creates its file 0600; under umask 002 every output is 0664, and so is the converted file."""
    import os
    import stat

    from geo_transfer.models.backbones.packaged import convert_packaged_weights
    from geo_transfer.models.backbones.weight_files import provenance_path

    before = os.umask(0o002)
    try:
        path = convert_packaged_weights("efficientnet_lite0", tmp_path / "weights")
    finally:
        os.umask(before)
    assert stat.S_IMODE(path.stat().st_mode) == stat.S_IMODE(provenance_path(path).stat().st_mode) == 0o664
    assert not list(path.parent.glob(".*.tmp"))


def test_kitti_sequences_are_taken_as_numbers_or_strings_alike(tmp_path):
    """``data.train_sequences=[6]`` (what an unquoted 06 reads as) is sequence 06 for train.py's checks, the data
    module and the sweep plan alike; what is no sequence is refused by name."""
    from hydra.utils import instantiate

    from geo_transfer.errors import ConfigError
    from geo_transfer.run.plan import job_plan
    from geo_transfer.run.prepare import check_numbers

    from conftest import compose

    plans = []
    for seqs in (["[6]", "[7]", "[8]"], ["['06']", "['07']", "['08']"]):
        overrides = ["task=fmatrix", "data=kitti", "data.ratio=0.2", "data.n=null",
                     *(f"data.{k}_sequences={s}" for k, s in zip(("train", "val", "test"), seqs, strict=True))]
        cfg = compose(overrides, tmp_path)
        check_numbers(cfg, overrides)  # train.py's type check (prepare_config)
        assert instantiate(cfg.data).sequences == {"train": ["06"], "val": ["07"], "test": ["08"]}
        plans.append(job_plan(cfg, "job").pairs)
    assert plans[0] == plans[1] and plans[0] is not None
    cfg = compose(["task=fmatrix", "data=kitti", "data.train_sequences=[abc]"], tmp_path)
    with pytest.raises(ConfigError, match=r"^data\.train_sequences=.*'abc'.*: expected .*a number in 0\.\.99 or a "
                                          r"two-digit string"):
        check_numbers(cfg)


# --- overrides that cannot take effect --------------------------------------------------------------------------


@pytest.mark.parametrize("overrides, pattern", [
    (["experiment=rigid_grid", "budget.epochs=1", "trainer.max_steps=10"],  # 1 epoch: quick to fail without the check
     r"^error: trainer\.max_steps=10 cannot take effect: budget\.mode=epochs \(budget\.study=rigid\) sets "
     r"trainer\.max_epochs, trainer\.max_steps, .*; give budget\.epochs=<epochs> for another length, or "
     r"budget\.mode=steps"),
    (["~data.tile_stride"], r"^error: ~data\.tile_stride cannot take effect as meant: the code that reads data would "
                            r"take its own default tile_stride=64, which no config or record shows; set "
                            r"data\.tile_stride=<value> instead$"),
])
def test_an_override_a_default_or_the_budget_would_overrule_is_refused(overrides, pattern, tmp_path, monkeypatch,
                                                                      capsys):
    base = [o for o in TINY_RUN if not o.startswith(("data.tile_stride=", "trainer.max_steps=",
                                                     "trainer.val_check_interval="))]
    run = tmp_path / "run"
    _refused(run_main("train.py", [*base, *overrides], run, monkeypatch, capsys), pattern, run)


def test_an_init_ckpt_run_refuses_a_backbone_the_checkpoint_would_overrule(tmp_path, monkeypatch, capsys):
    from geo_transfer.run.training import train

    from conftest import compose

    small = ["backbone.img_size=64", "data.crop_size=64"]
    source = train(compose([*TINY_RUN, *small], tmp_path / "source"))
    target = [*TINY_RUN, *small, f"init_ckpt={source['checkpoint']}"]
    run = tmp_path / "run"
    _refused(run_main("train.py", [*target, "backbone=tiny_vit"], run, monkeypatch, capsys),
             rf"^error: backbone\.name=tiny_vit cannot apply: init_ckpt={re.escape(source['checkpoint'])} starts from "
             r"the source run's network, whose backbone\.name is tiny_resnet \(backbone, encoder, task\.head come "
             r"from the checkpoint\); drop backbone$", run)
    # the same backbone, and what the run keeps choosing (backbone.freeze_blocks), are no conflict
    from geo_transfer.run.prepare import prepare_config

    given = [*target, "backbone=tiny_resnet", "backbone.freeze_blocks=1"]
    prepared = prepare_config(compose(given, tmp_path / "fine"), "fit", given)
    assert (prepared.cfg.backbone.name, prepared.cfg.backbone.freeze_blocks) == ("tiny_resnet", 1)


# --- a signal while SIFT matches a group ------------------------------------------------------------------------


def test_a_signal_while_sift_matches_stops_at_once_and_keeps_the_finished_pairs(tmp_path, monkeypatch):
    """A stop signal arrives while the 6th of 120 pairs is matched: the build stops after the pairs under way (not
    after the whole group), writes them, and the re-run matches only the rest."""
    import os
    import signal
    import threading
    from dataclasses import dataclass

    import numpy as np

    from geo_transfer.data.pairs import correspondences
    from geo_transfer.run.preemption import RunInterrupted, StopOnSignal

    @dataclass
    class Request:  # what the cache reads of a request: its group and key (match_pair is replaced)
        i: int
        group: str = "seq00"

        def entry_key(self) -> str:
            return f"p{self.i}"

    matched, lock, sent = [], threading.Lock(), []

    def match_pair(request, cfg, image_size, features):
        with lock:
            matched.append(request.i)
            if len(matched) == 6 and not sent:
                sent.append(os.kill(os.getpid(), signal.SIGTERM))
        threading.Event().wait(0.02)
        return np.full((3, 2), request.i, np.float32), np.full((3, 2), -request.i, np.float32)

    monkeypatch.setattr(correspondences, "match_pair", match_pair)
    cfg = correspondences.CorrespondenceConfig.from_dict({"threads": 2})
    requests = [Request(i) for i in range(120)]
    cache = correspondences.CorrespondenceCache(tmp_path / "cache", "test", cfg, 64)
    with pytest.raises(RunInterrupted), StopOnSignal(tmp_path / "run"):
        cache.get(requests)
    assert len(matched) < 20, len(matched)  # stopped after the pairs under way, not after all 120
    again = correspondences.CorrespondenceCache(tmp_path / "cache", "test", cfg, 64)
    matched.clear()
    points = again.get(requests)
    assert (again.loaded, again.computed) == (120 - len(matched), len(matched)) and again.loaded >= 6
    assert all(float(p1[0, 0]) == i and float(p2[0, 0]) == -i for i, (p1, p2) in enumerate(points))


# --- a full disk anywhere but a checkpoint ----------------------------------------------------------------------


def _full_disk(monkeypatch, names):
    """Writes of the files ``names`` (by their temporary files, ``.<name>.<pid>.tmp``) find the disk full halfway."""
    import errno
    from pathlib import Path

    write_text = Path.write_text

    def full(self, text, *args, **kwargs):
        if any(self.name.startswith(f".{name}.") for name in names):
            write_text(self, text[: len(text) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        return write_text(self, text, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", full)


@pytest.mark.parametrize("full", [["metrics.json"], ["metrics.json", "failed.json"]])
def test_a_full_disk_at_metrics_json_is_one_line_that_keeps_the_test_result(full, tmp_path, monkeypatch, capsys):
    """The test result survives a record that cannot be written: in ``failed.json`` (``result``) and, when that
    cannot be written either, in the error line itself; nothing half-written is left."""
    import json

    _full_disk(monkeypatch, full)
    run = tmp_path / "run"
    line = _refused(run_main("train.py", TINY_RUN, run, monkeypatch, capsys),
                    rf"^error: no space left in {run} for the record metrics\.json: it needs about \d+ KiB and \d+ "
                    r"(KiB|MiB) are free; free some space there, or give the run a directory on a larger disk "
                    r"\(hydra\.run\.dir\)\. The test result it would have held: loss=\S+, shift_l2_px=\S+, angle_mae_deg=\S+ "
                    r"\(all of it in failed\.json, when that could be written\)$", run)
    numbers = dict(m.groups() for m in re.finditer(r"(\w+)=([-\d.e+]+)[,( ]", line.split("would have held: ")[1]))
    assert {"shift_l2_px", "angle_mae_deg"} <= set(numbers), line
    assert not list(run.rglob("*.tmp")) and not list(run.rglob(".metrics.json*"))
    if "failed.json" in full:
        assert not (run / "failed.json").exists()
        return
    result = json.loads((run / "failed.json").read_text())["result"]
    assert {k: float(v) for k, v in numbers.items()} == pytest.approx(result["test"], rel=1e-5)
    assert result["checkpoint"].endswith(".ckpt")


@pytest.mark.parametrize("where", ["lock file created", "lock file written", "image cache written"])
def test_a_cache_directory_on_a_full_disk_is_one_line_and_leaves_no_file(where, tmp_path, monkeypatch, capsys):
    """A full disk where the run builds its image cache: one line naming the cache directory, and neither the lock
    file this run created nor a temporary file left in it."""
    import errno
    import os

    import numpy as np

    from geo_transfer.data.pairs import build_lock, images

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    if where == "lock file created":  # no inode left
        open_ = os.open
        monkeypatch.setattr(build_lock.os, "open", lambda p, *a, **k: (full if str(p).endswith(".npy.lock") else open_)(
            p, *a, **k))
    elif where == "lock file written":  # created, but its first block does not fit
        monkeypatch.setattr(build_lock.os, "pwrite", full)
    else:
        def half(f, array):
            f.write(np.zeros(100, np.uint8).tobytes())
            full()

        monkeypatch.setattr(images.np, "save", half)
    run, cache = tmp_path / "run", tmp_path / "cache"
    what = {"image cache written": r"the image cache sample-train-\w+\.npy: it needs about \d+ (KiB|MiB) and \d+ (KiB|MiB) "
                                   r"are free;"}.get(where, rf"the lock file \.sample-train-\w+\.npy\.lock: \d+ (KiB|MiB) "
                                                            rf"are free; it is needed to build the image cache {cache}/")
    _refused(run_main("train.py", TINY_RUN, run, monkeypatch, capsys),
             rf"^error: no space left in {cache} for {what}.* free some space there, or give the cache a directory "
             r"on a larger disk \(paths\.cache_dir, GEO_TRANSFER_CACHE\)$", run)
    left = {p.name: p.stat().st_size for p in cache.rglob("*") if p.is_file()}
    if where == "image cache written":  # released as after any build: the lock file emptied, no temporary file
        assert list(left.values()) == [0] and all(n.endswith(".npy.lock") for n in left), left
    else:
        assert left == {}

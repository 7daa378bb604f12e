"""``prepare_config``: every check of a config, the budget's included, before any data is read. The command line is
run as a user runs it, with a data root that does not exist: a bad ``budget.*`` value must stop it with exit 2 and
one ``error:`` line naming that value, not the missing data (which only a data module that opened it would find)."""

from __future__ import annotations

import pytest

from geo_transfer.run.budget import check_budget
from geo_transfer.run.prepare import prepare_config

from conftest import FAST_RIGID, compose, run_main

MISSING_ROOT = "data.root=/does/not/exist"


@pytest.mark.parametrize("overrides, pattern", [
    (["+budget.mode=bogus"], "error: budget.mode='bogus': expected one of steps, epochs"),
    (["+budget.mode=epochs"], "error: budget.mode=epochs needs the epochs of a study"),
    # before prepare_config, these two were raised after the data module's setup (the missing root first)
    (["experiment=rigid_grid", "budget.epochs={0.5: 10}"], "error: budget.epochs entry 0: 10; expected a positive"),
    (["experiment=kitti_grid", "data.ratio=0.33"], "error: data.ratio=0.33 has no entry in the budget's epochs table"),
])
def test_a_bad_budget_value_exits_2_before_any_data_is_read(tmp_path, overrides, pattern, monkeypatch, capsys):
    code, err = run_main("train.py", [MISSING_ROOT, *overrides], tmp_path / "run", monkeypatch, capsys,
                         cache=tmp_path / "cache")
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2 and len(errors) == 1 and errors[0].startswith(pattern), err[-3000:]
    assert "Traceback" not in err and "/does/not/exist" not in errors[0]
    assert not (tmp_path / "run" / "metrics.json").exists() and (tmp_path / "run" / "failed.json").exists()


@pytest.mark.parametrize("protocol", ["authors", "ours"])
@pytest.mark.parametrize("experiment", ["rigid_grid", "kitti_grid", "flyingthings_grid", "mini_study", "demo"])
def test_every_shipped_budget_passes_the_check(tmp_path, experiment, protocol):
    check_budget(compose([f"experiment={experiment}", f"protocol={protocol}"], tmp_path))


def test_prepare_config_keeps_the_requested_config_and_changes_nothing_else(tmp_path):
    cfg = compose([*FAST_RIGID], tmp_path)
    before = cfg.copy()
    prepared = prepare_config(cfg, "fit")
    assert prepared.cfg is cfg and cfg == before and prepared.init is None
    assert prepared.requested["optim"]["_target_"] == "torch.optim.Adam"
    with pytest.raises(ValueError, match="stage='predict'"):
        prepare_config(cfg, "predict")

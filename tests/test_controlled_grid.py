"""``experiment=controlled_grid`` and ``experiment=adapters_grid``: their jobs, their plan, and the controlled
comparison's figure (one panel per pair, with the paired t-test per size; references: scipy's ``ttest_rel`` on
the runs' own numbers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from test_backbones_beyond import small  # noqa: F401  (the fixture: the four backbones built small)

from geo_transfer.models.backbones import controlled_pairs
from geo_transfer.results.collect import metrics_row, tidy_frame
from geo_transfer.results.controlled import pair_tests, plot_controlled_pairs
from geo_transfer.run.plan import compose_jobs, format_plan, job_plan, total_steps

PAIRED = [name for pair in controlled_pairs().values() for name in pair]
KITTI_RATIOS = [0.2, 0.1, 0.05, 0.0375, 0.025, 0.015, 0.008, 0.004, 0.002]


@pytest.fixture(scope="module")
def grids() -> dict[str, list]:
    """The composed jobs of both grids (composing is the slow part: once for the module)."""
    return {name: compose_jobs([f"experiment={name}"]) for name in ("controlled_grid", "adapters_grid")}


def test_controlled_grid_holds_the_pretraining_fixed_under_the_papers_protocol(grids):
    jobs = grids["controlled_grid"]
    assert len(jobs) == 4 * 9 * 3
    cfgs = [cfg for _, cfg in jobs]
    assert sorted({c.backbone.name for c in cfgs}) == sorted(PAIRED)
    assert sorted({c.data.ratio for c in cfgs}, reverse=True) == KITTI_RATIOS
    assert {c.data.split for c in cfgs} == {0, 1, 2}
    assert {(c.task.name, c.data.name if "name" in c.data else "kitti", c.protocol, c.budget.study) for c in cfgs} \
        == {("fmatrix", "kitti", "authors", "kitti")}
    assert {(c.finetune, c.backbone.freeze_blocks) for c in cfgs} == {("full", 0)}
    jobs_plan = [job_plan(cfg, name) for name, cfg in jobs]
    # the same budget per size for every backbone: the comparison is the architecture's alone
    by_job = {j.name.replace(f"backbone={j.backbone},", ""): [] for j in jobs_plan}
    for j in jobs_plan:
        by_job[j.name.replace(f"backbone={j.backbone},", "")].append(j.steps)
    assert all(len(set(steps)) == 1 and len(steps) == 4 for steps in by_job.values())
    assert total_steps(jobs_plan) > 0


def test_adapters_grid_pairs_lora_with_the_freezing_depths(grids):
    jobs = grids["adapters_grid"]
    assert len(jobs) == 2 * 5 * 9 * 3
    settings = {(c.backbone.name, c.finetune, c.backbone.freeze_blocks) for _, c in jobs}
    assert settings == {(b, "lora", 0) for b in ("clip_vitb32", "dinov3_vitb16")} | {
        (b, "full", k) for b in ("clip_vitb32", "dinov3_vitb16") for k in (0, 4, 8, 12)}
    assert {c.lora.rank for _, c in jobs} == {8}
    lora16 = compose_jobs(["experiment=adapters_grid", "lora.rank=16", "data.ratio=0.2", "data.split=0"])
    assert len(lora16) == 10 and {c.lora.rank for _, c in lora16} == {16}


def test_sweeps_plan_prints_the_jobs_and_totals(grids):
    """What `python -m geo_transfer.run.sweeps plan experiment=<grid>` prints (plan.format_plan of the same jobs)."""
    for name, jobs, prefix in (("controlled_grid", 108, "backbone="), ("adapters_grid", 270, "adaptation=")):
        printed = format_plan([job_plan(cfg, job) for job, cfg in grids[name]])
        assert f"{jobs} jobs, " in printed and "optimizer steps in total" in printed
        assert len([line for line in printed.splitlines() if line.startswith(prefix)]) == jobs
    assert printed.count("adaptation=lora,") == 2 * 9 * 3


def _synthetic_runs(rng: np.random.Generator) -> pd.DataFrame:
    """Runs of the two pairs at three sizes x five splits: the ViT better by a known margin in one pair."""
    records = []
    for pretraining, (cnn, vit) in controlled_pairs().items():
        for n in (32, 128, 512):
            for split in range(5):
                base = 10.0 / np.sqrt(n) + rng.normal(0, 0.05)  # the split's difficulty, shared by both
                for backbone, family, shift in ((cnn, "cnn", 0.3 if pretraining.startswith("DINO") else 0.0),
                                                (vit, "vit", 0.0)):
                    records.append({
                        "task": "fmatrix", "data": "kitti", "pairing": "stereo", "backbone": backbone,
                        "family": family, "n_train": n, "split": split, "seed": 0, "freeze_blocks": 0,
                        "frozen": False, "finetune": "full", "encoder": {"inputs": "both", "features": "conv"},
                        "params": {"backbone": 86_000_000, "trainable": 1, "total": 2},
                        "test": {"sed": base + shift + rng.normal(0, 0.01)}, "baselines": {}})
    return tidy_frame([metrics_row(r, Path(f"/runs/{i}")) for i, r in enumerate(records)])


def test_pair_tests_are_scipys_paired_test_per_size():
    df = _synthetic_runs(np.random.default_rng(0))
    cnn, vit = controlled_pairs()["DINOv3 LVD-1689M"]
    tests = pair_tests(df, cnn, vit, "sed")
    assert list(tests["n_train"]) == [32, 128, 512] and set(tests["n"]) == {5}
    for _, row in tests.iterrows():
        cells = df[df["n_train"] == row["n_train"]].sort_values("split")
        a = cells[cells["backbone"] == cnn]["test_sed"].to_numpy()
        b = cells[cells["backbone"] == vit]["test_sed"].to_numpy()
        ref = stats.ttest_rel(a, b)
        assert row["t"] == pytest.approx(ref.statistic) and row["p"] == pytest.approx(ref.pvalue)
        assert row["mean_diff"] == pytest.approx(0.3, abs=0.03) and row["p"] < 1e-3  # the CNN 0.3 worse
    clip = pair_tests(df, *controlled_pairs()["CLIP LAION-400M"], "sed")
    assert (clip["mean_diff"].abs() < 0.03).all()


def test_figure_has_one_panel_per_pair(tmp_path):
    df = _synthetic_runs(np.random.default_rng(1))
    paths = plot_controlled_pairs(df, tmp_path)
    assert [p.name for p in paths] == ["controlled_fmatrix_kitti_stereo_sed.png"]
    one_pair = df[df["backbone"].isin(controlled_pairs()["CLIP LAION-400M"])]
    assert len(plot_controlled_pairs(one_pair, tmp_path / "one")) == 1
    only_cnns = df[df["family"] == "cnn"]
    assert plot_controlled_pairs(only_cnns, tmp_path / "none") == []  # no pair with both its backbones


@pytest.mark.slow
@pytest.mark.usefixtures("small")
def test_a_tiny_controlled_grid_runs_end_to_end_into_the_figure(tmp_path):
    """The jobs of ``experiment=controlled_grid`` (composed as `train.py -m` composes them) on the sample data,
    with the four backbones built small at random weights, one size x two splits, each trained and tested; then
    ``python -m geo_transfer.results`` draws the pairs' figure from the sweep directory."""
    from omegaconf import open_dict

    from geo_transfer.results.__main__ import main as results_main
    from geo_transfer.run.training import train

    tiny = ["task=fmatrix", "data=sample", "protocol=ours", "budget.mode=steps", "data.n=4", "data.split=0,1",
            "trainer=cpu", "logger=none", "trainer.max_steps=2", "data.batch_size=2", "data.num_workers=0",
            "+trainer.limit_val_batches=1", "+trainer.limit_test_batches=1", "test.baselines=false",
            "backbone.pretrained=false", "encoder.conv_channels=[8,16]", "task.head.hidden=[16,16]", "panel_pairs=0",
            "trainer.enable_progress_bar=false", f"paths.cache_dir={tmp_path / 'cache'}"]
    jobs = compose_jobs(["experiment=controlled_grid", *tiny, "data.ratio=0.2"])
    assert len(jobs) == 4 * 2
    sweep = tmp_path / "multiruns" / "controlled_grid"
    for name, cfg in jobs:
        with open_dict(cfg):
            del cfg.data["ratio"]  # the KITTI size axis; the sample data is sized by data.n
            cfg.paths.output_dir = str(sweep / name)
        train(cfg)
    out = tmp_path / "results"
    assert results_main([str(sweep), "--out", str(out)]) == 0
    assert [p.name for p in out.glob("controlled_*.png")] == ["controlled_fmatrix_sample_sed.png"]
    df = pd.read_csv(out / "runs.csv")
    assert sorted(df["backbone"].unique()) == sorted(PAIRED) and set(df["split"]) == {0, 1}

"""Tests of geo_transfer.results on synthetic sweep directories with known numbers.

The synthetic sweep mimics a Hydra multirun tree: a main F-matrix comparison (4 backbones of both
families x 3 sizes x 3 splits), a rigid sweep (null pairing), a freeze grid, an encoder ablation,
a cross-domain pair (zero-shot and head fine-tuning), one failed run, one interrupted run and two
malformed metrics files. Every metric value is recorded in ``SyntheticSweep.runs`` so expected
statistics are computed independently with numpy/scipy.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from geo_transfer.results import (
    collect_runs,
    main_runs,
    paired_ttest,
    plot_ablation,
    plot_cross_domain,
    plot_freeze_grid,
    plot_learning_curves,
    plot_size_bars,
    read_runs_csv,
    summary_table,
    to_latex,
    to_markdown,
    write_results,
)
from geo_transfer.results.collect import metrics_row, tidy_frame
from geo_transfer.results.figures import backbone_styles
from geo_transfer.results.stats import best_vs_others

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

FM_BACKBONES = {  # name: (family, backbone params, base sed at 32 pairs)
    "dino_vitb16": ("vit", 85_800_000, 1.0),
    "vit_small_patch16": ("vit", 21_700_000, 1.4),
    "resnet50": ("cnn", 23_500_000, 1.8),
    "convnext_tiny": ("cnn", 27_800_000, 1.6),
}
FM_SIZES, FM_SPLITS = (32, 128, 512), (0, 1, 2)
RIGID_BACKBONES = ("dino_vitb16", "resnet50")
RIGID_SIZES, RIGID_SPLITS = (32, 256), (0, 1)
N_COMPLETED = 36 + 8 + 12 + 9 + 12 + 3 + 6


@dataclass
class SyntheticSweep:
    root: Path
    runs: list[dict] = field(default_factory=list)  # the metrics.json records written
    failed_dir: Path | None = None
    incomplete_dir: Path | None = None
    malformed: list[Path] = field(default_factory=list)

    def values(self, metric: str = "sed", **where) -> np.ndarray:
        """Test metric of the recorded runs matching ``where``, sorted by (n_train, split)."""
        chosen = [r for r in self.runs if all(_field(r, k) == v for k, v in where.items())]
        chosen.sort(key=lambda r: (r["n_train"], r["split"]))
        return np.array([r["test"][metric] for r in chosen])


def _field(record: dict, key: str):
    if key in ("inputs", "features"):
        return record["encoder"][key]
    return record.get(key)


def _record(task, data, pairing, backbone, n_train, split, test, baselines, **extra):
    """A metrics.json record in the training code's schema; ``extra`` overrides fields."""
    family, params = FM_BACKBONES[backbone][:2]
    record = {
        "task": task, "data": data, "pairing": pairing, "backbone": backbone, "family": family,
        "n_train": n_train, "split": split, "seed": split, "freeze_blocks": 0, "frozen": False,
        "finetune": "full", "encoder": {"inputs": "both", "features": "conv"}, "source": None,
        "zero_shot": False, "params": {"backbone": params, "trainable": params // 10, "total": params + 1000},
        "test": test, "baselines": baselines, "run_dir": "/elsewhere/run", "wall_time_s": 12.5,
    }  # fmt: skip
    for key, value in extra.items():
        if key in ("inputs", "features"):
            record["encoder"] = {**record["encoder"], key: value}
        else:
            record[key] = value
    record["overrides"] = [f"backbone={backbone}", f"data.n={n_train}", f"data.split={split}"]
    return record


def _write_run(run_dir: Path, record: dict | None, overrides: list[str]) -> None:
    (run_dir / ".hydra").mkdir(parents=True)
    (run_dir / ".hydra" / "config.yaml").write_text("backbone:\n  name: x\n")
    (run_dir / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    if record is not None:
        (run_dir / "metrics.json").write_text(json.dumps(record))


def make_sweep(root: Path) -> SyntheticSweep:
    """Write the synthetic sweep tree under ``root`` and return its known numbers."""
    rng = np.random.default_rng(7)
    sweep = SyntheticSweep(root)
    counters: dict[Path, int] = {}

    def add(directory: Path, record: dict) -> None:
        """Write ``record`` as the next numbered run of the sweep ``directory``."""
        counters[directory] = counters.get(directory, -1) + 1
        _write_run(directory / str(counters[directory]), record, record["overrides"])
        sweep.runs.append(record)

    def fmatrix(data, backbone, n, split, base, **extra):
        sed = base * (32 / max(n, 32)) ** 0.25 + rng.normal(0.0, 0.05)  # a zero-shot run has n = 0
        test = {"sed": float(sed), "ad": float(sed / 100), "sampson": float(0.3 * sed)}
        baselines = {
            "constant": {"sed": 5.0 + 0.1 * split},
            "gt": {"sed": 0.2},
            "sift_ransac": {"sed": 2.5 + 0.05 * split},
        }
        return _record("fmatrix", data, "stereo", backbone, n, split, test, baselines, **extra)

    main = root / "multirun" / "2026-12-13" / "10-00-00"
    for backbone, (_, _, base) in FM_BACKBONES.items():
        for n in FM_SIZES:
            for split in FM_SPLITS:
                add(main, fmatrix("kitti", backbone, n, split, base))
    for k, backbone in enumerate(RIGID_BACKBONES):
        for n in RIGID_SIZES:
            for split in RIGID_SPLITS:
                shift = 6.0 - 1.5 * k - np.log2(n / 32) * 0.5 + rng.normal(0.0, 0.1)
                test = {
                    "shift_l2_px": float(shift),
                    "angle_mae_deg": float(shift / 3),
                    "loss": float(shift / 10),
                }
                baselines = {"zero": {"shift_l2_px": 12.0 + split, "angle_mae_deg": 8.0}}
                add(main, _record("rigid", "imagenette", None, backbone, n, split, test, baselines))

    extra = root / "multirun" / "2026-12-13" / "11-00-00"  # nested one level deeper: freeze/0, ablation/0
    for n in (32, 128):
        for blocks in (4, 8):
            for split in FM_SPLITS:
                add(
                    extra / "freeze",
                    fmatrix("kitti", "dino_vitb16", n, split, 1.0 + 0.05 * blocks, freeze_blocks=blocks),
                )
    for features, inputs in (("pooled", "both"), ("conv", "stacked"), ("pooled", "stacked")):
        base = 1.8 + 0.3 * (features == "pooled") + 0.2 * (inputs == "stacked")
        for split in FM_SPLITS:
            add(
                extra / "ablation",
                fmatrix("kitti", "resnet50", 128, split, base, features=features, inputs=inputs),
            )

    cross = root / "multirun" / "2026-12-14" / "09-00-00"
    for backbone in ("dino_vitb16", "resnet50"):
        for n in (32, 128):
            for split in FM_SPLITS:
                add(cross, fmatrix("flyingthings", backbone, n, split, FM_BACKBONES[backbone][2] + 0.5))
    transfer = {"source": "kitti", "finetune": "head"}
    for split in FM_SPLITS:
        add(cross, fmatrix("flyingthings", "dino_vitb16", 0, split, 3.0, zero_shot=True, **transfer))
    for n in (32, 128):
        for split in FM_SPLITS:
            add(cross, fmatrix("flyingthings", "dino_vitb16", n, split, 1.7, extra_key={"x": 1}, **transfer))

    sweep.failed_dir = cross / "21"
    _write_run(sweep.failed_dir, None, ["backbone=broken_net", "data.n=32"])
    failure = {"exception": "RuntimeError: CUDA out of memory\nmore", "traceback": "...", "config": {}}
    failure["overrides"] = ["backbone=broken_net", "data.n=32"]
    (sweep.failed_dir / "failed.json").write_text(json.dumps(failure))
    sweep.incomplete_dir = cross / "22"
    _write_run(sweep.incomplete_dir, None, ["backbone=slow_net", "data.n=512"])
    bad_json, no_test = cross / "23", cross / "24"
    for directory in (bad_json, no_test):
        _write_run(directory, None, ["backbone=bad"])
    (bad_json / "metrics.json").write_text('{"task": "fmatrix",\n "test": {"sed": 1.0,,}}')
    (no_test / "metrics.json").write_text(
        json.dumps({"task": "fmatrix", "data": "kitti", "backbone": "x", "n_train": 32})
    )
    sweep.malformed = [bad_json / "metrics.json", no_test / "metrics.json"]
    return sweep


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> SyntheticSweep:
    return make_sweep(tmp_path_factory.mktemp("sweep"))


@pytest.fixture(scope="module")
def collection(sweep):
    return collect_runs([sweep.root / "multirun"])


# --- collection -------------------------------------------------------------------------------


def test_collect_counts_rows_and_statuses(sweep, collection):
    assert len(collection.df) == N_COMPLETED == len(sweep.runs)
    assert [r.run_dir for r in collection.failed] == [sweep.failed_dir.resolve()]
    assert collection.failed[0].overrides == ("backbone=broken_net", "data.n=32")
    assert collection.failed[0].exception.startswith("RuntimeError: CUDA out of memory")
    assert [r.run_dir for r in collection.incomplete] == [sweep.incomplete_dir.resolve()]
    assert collection.incomplete[0].overrides == ("backbone=slow_net", "data.n=512")
    assert sorted(m.path for m in collection.malformed) == sorted(p.resolve() for p in sweep.malformed)
    errors = {m.path.parent.name: m.error for m in collection.malformed}
    assert errors["23"].startswith("invalid JSON at line 2 column")
    assert "missing required key(s) test" in errors["24"]
    report = collection.report()
    assert f"{sweep.malformed[0].resolve()}: invalid JSON at line 2" in report
    assert f"{N_COMPLETED} completed, 1 failed, 1 incomplete, 2 malformed" in report
    assert "backbone=broken_net" in report and "backbone=slow_net" in report


def test_collect_columns_and_values(sweep, collection):
    df = collection.df
    required = [
        "task",
        "data",
        "pairing",
        "backbone",
        "family",
        "params",
        "trainable",
        "n_train",
        "split",
        "seed",
        "freeze_blocks",
        "frozen",
        "finetune",
        "inputs",
        "features",
        "source",
        "target",
        "zero_shot",
        "test_sed",
        "test_ad",
        "test_sampson",
        "test_shift_l2_px",
        "test_angle_mae_deg",
        "test_loss",
        "constant_sed",
        "gt_sed",
        "sift_ransac_sed",
        "zero_shift_l2_px",
        "zero_angle_mae_deg",
        "run_dir",
    ]
    assert not set(required) - set(df.columns)
    assert "extra_key" not in df.columns  # unknown keys are ignored
    assert set(df["family"]) == {"vit", "cnn"}
    cross = df[df["source"].notna()]
    assert len(cross) == 9 and (cross["target"] == cross["data"]).all() and (cross["source"] == "kitti").all()
    assert df.loc[df["source"].isna(), "target"].isna().all()
    assert df.loc[df["task"] == "rigid", "pairing"].isna().all()
    # run_dir is where the file was found, not the path recorded inside it
    assert all(Path(p, "metrics.json").is_file() for p in df["run_dir"])
    resnet = df[(df["backbone"] == "resnet50") & (df["task"] == "fmatrix") & (df["data"] == "kitti")]
    assert resnet["params"].iloc[0] == 23_500_000 and resnet["trainable"].iloc[0] == 2_350_000
    # every recorded value arrives in its column (sum over all runs, order independent)
    assert df["test_sed"].sum() == pytest.approx(sum(r["test"].get("sed", 0.0) for r in sweep.runs))


def test_collect_missing_path_raises(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        collect_runs(tmp_path / "nowhere")


def test_main_runs_pick_the_shared_setting(collection):
    main = main_runs(collection.df)
    kitti = main[(main["task"] == "fmatrix") & (main["data"] == "kitti")]
    assert len(kitti) == 36
    assert (
        set(kitti["freeze_blocks"]) == {0}
        and set(kitti["features"]) == {"conv"}
        and set(kitti["inputs"]) == {"both"}
    )
    assert main["source"].isna().all()
    assert len(main[main["task"] == "rigid"]) == 8


# --- tables -----------------------------------------------------------------------------------


def test_summary_table_mean_std_against_numpy(sweep, collection):
    main = main_runs(collection.df)
    table = summary_table(main[main["data"] == "kitti"], "sed", baselines=True)
    assert table.columns.names == ["n_train", "stat"]
    assert list(table.columns) == [(n, s) for n in FM_SIZES for s in ("mean", "std", "n")]
    for backbone in FM_BACKBONES:
        for n in FM_SIZES:
            values = sweep.values(
                task="fmatrix",
                data="kitti",
                backbone=backbone,
                n_train=n,
                freeze_blocks=0,
                features="conv",
                inputs="both",
            )
            row = table.loc[("fmatrix", "kitti", "stereo", backbone)]
            assert row[(n, "mean")] == pytest.approx(np.mean(values))
            assert row[(n, "std")] == pytest.approx(np.std(values, ddof=1))
            assert row[(n, "n")] == 3
    kitti = table.loc[("fmatrix", "kitti", "stereo")]
    assert not kitti.xs("mean", axis=1, level="stat").isna().any().any()
    constant = kitti.loc["constant F"]
    for n in FM_SIZES:
        assert constant[(n, "mean")] == pytest.approx(np.mean([5.0, 5.1, 5.2]))
        assert constant[(n, "std")] == pytest.approx(np.std([5.0, 5.1, 5.2], ddof=1))
    assert kitti.loc["GT floor"][(32, "mean")] == pytest.approx(0.2)
    # CNNs before ViTs, each by size; the baselines below
    assert list(kitti.index) == [
        "resnet50",
        "convnext_tiny",
        "vit_small_patch16",
        "dino_vitb16",
        "constant F",
        "SIFT+RANSAC",
        "GT floor",
    ]


def test_summary_table_keeps_null_pairing(sweep, collection):
    # both tasks go in: the F-matrix runs report no shift_l2_px and must not appear as empty rows
    table = summary_table(main_runs(collection.df), "shift_l2_px", baselines=True)
    assert list(table.columns.get_level_values(0).unique()) == list(RIGID_SIZES)
    index = list(table.index)
    assert len(index) == 3 and all(pd.isna(key[2]) for key in index)
    assert index[-1][3] == "zero transform"
    dino = table.xs("dino_vitb16", level="backbone").iloc[0]
    values = sweep.values("shift_l2_px", task="rigid", backbone="dino_vitb16", n_train=256)
    assert dino[(256, "mean")] == pytest.approx(values.mean())
    assert table.xs("zero transform", level="backbone").iloc[0][(32, "mean")] == pytest.approx(12.5)


def test_summary_table_baselines_close_each_block(collection):
    table = summary_table(main_runs(collection.df), "sed", baselines=True)
    labels = [(key[1], key[3]) for key in table.index]
    assert labels == [
        ("flyingthings", "resnet50"), ("flyingthings", "dino_vitb16"),
        ("flyingthings", "constant F"), ("flyingthings", "SIFT+RANSAC"), ("flyingthings", "GT floor"),
        ("kitti", "resnet50"), ("kitti", "convnext_tiny"), ("kitti", "vit_small_patch16"), ("kitti", "dino_vitb16"),
        ("kitti", "constant F"), ("kitti", "SIFT+RANSAC"), ("kitti", "GT floor"),
    ]  # fmt: skip
    markdown = to_markdown(table)
    # each block has its own best: dino_vitb16 on both datasets, at every size it was run
    assert markdown.count("**") == 2 * (2 + 3)


def test_summary_table_marks_missing_combinations(collection):
    freeze = collection.df[(collection.df["backbone"] == "dino_vitb16") & (collection.df["data"] == "kitti")]
    table = summary_table(freeze, "sed", by=("backbone", "freeze_blocks"))
    # freeze depths 4 and 8 were only run at 32 and 128 pairs
    assert table.loc[("dino_vitb16", 4), (512, "n")] == 0 and np.isnan(
        table.loc[("dino_vitb16", 4), (512, "mean")]
    )
    assert table.loc[("dino_vitb16", 4), (128, "n")] == 3


def _hand_table() -> pd.DataFrame:
    """Two backbones, two splits, one size, values chosen for round numbers; plus a GT floor of 0.1."""
    rows = []
    for backbone, family, values in (("dino_vitb16", "vit", (1.4, 1.6)), ("resnet50", "cnn", (2.0, 2.2))):
        for split, value in enumerate(values):
            record = {
                "task": "fmatrix",
                "data": "kitti",
                "pairing": "stereo",
                "backbone": backbone,
                "family": family,
                "n_train": 32,
                "split": split,
                "test": {"sed": value},
                "baselines": {"gt": {"sed": 0.1}},
            }
            rows.append(metrics_row(record, Path(f"/runs/{backbone}/{split}")))
    return tidy_frame(rows)


def test_markdown_and_latex_contain_expected_values():
    table = summary_table(_hand_table(), "sed", by=("backbone",), baselines=True)
    markdown = to_markdown(table, caption="F on KITTI")
    # mean 1.5, sample std 0.1414 -> "1.50 ± 0.14"; mean 2.1 -> "2.10 ± 0.14"; best (lowest) in bold
    assert "| dino_vitb16 | **1.50 ± 0.14** |" in markdown
    assert "| resnet50 | 2.10 ± 0.14 |" in markdown
    assert "| GT floor | 0.100 ± 0.000 |" in markdown  # the floor is lower but never marked best
    assert "over 2 splits" in markdown and "F on KITTI" in markdown
    latex = to_latex(table, caption="F on KITTI", label="tab:f")
    for piece in (
        r"\toprule",
        r"\midrule",
        r"\bottomrule",
        r"\begin{tabular}{lc}",
        r"\label{tab:f}",
        r"dino\_vitb16 & \textbf{1.50 $\pm$ 0.14} \\",
        r"resnet50 & 2.10 $\pm$ 0.14 \\",
        r"\multicolumn{1}{c}{n\_train}",
    ):
        assert piece in latex, piece
    # the baselines sit below their own rule
    assert latex.index(r"resnet50 &") < latex.rindex(r"\midrule") < latex.index("GT floor")
    assert "textbf{0.1" not in latex


def test_markdown_counts_split_deviations(sweep, collection):
    df = collection.df
    kitti = main_runs(df)
    kitti = kitti[
        (kitti["data"] == "kitti")
        & ~((kitti["backbone"] == "resnet50") & (kitti["split"] == 2) & (kitti["n_train"] == 32))
    ]
    markdown = to_markdown(summary_table(kitti, "sed", by=("backbone",)))
    assert markdown.count("(n=2)") == 1 and "over 3 splits" in markdown


# --- statistics -------------------------------------------------------------------------------


def test_paired_ttest_equals_scipy(sweep, collection):
    main = main_runs(collection.df)
    kitti = main[(main["task"] == "fmatrix") & (main["data"] == "kitti")]
    result = paired_ttest(kitti, "dino_vitb16", "resnet50", "sed")
    a = sweep.values(
        task="fmatrix", data="kitti", backbone="dino_vitb16", freeze_blocks=0, features="conv", inputs="both"
    )
    b = sweep.values(
        task="fmatrix", data="kitti", backbone="resnet50", freeze_blocks=0, features="conv", inputs="both"
    )
    reference = stats.ttest_rel(a, b)
    assert result["n"] == 9
    assert result["t"] == pytest.approx(reference.statistic) and result["p"] == pytest.approx(
        reference.pvalue
    )
    assert result["mean_diff"] == pytest.approx(np.mean(a - b))
    at_128 = paired_ttest(kitti[kitti["n_train"] == 128], "dino_vitb16", {"backbone": "resnet50"}, "test_sed")
    assert at_128["n"] == 3 and at_128["p"] == pytest.approx(stats.ttest_rel(a[3:6], b[3:6]).pvalue)


def test_paired_ttest_large_difference_has_small_p():
    rng = np.random.default_rng(0)
    base = rng.uniform(1.0, 3.0, size=8)
    rows = []
    for backbone, shift in (("good", 0.0), ("bad", 1.0)):
        for split, value in enumerate(base + shift + rng.normal(0.0, 0.01, size=8)):
            record = {
                "task": "fmatrix",
                "data": "kitti",
                "backbone": backbone,
                "n_train": 32,
                "split": split,
                "test": {"sed": float(value)},
            }
            rows.append(metrics_row(record, Path(f"/r/{backbone}{split}")))
    result = paired_ttest(tidy_frame(rows), "good", "bad", "sed")
    assert result["n"] == 8 and result["p"] < 1e-6 and result["mean_diff"] == pytest.approx(-1.0, abs=0.02)
    one = paired_ttest(tidy_frame(rows[:1] + rows[8:9]), "good", "bad", "sed")
    assert one["n"] == 1 and np.isnan(one["p"])


def test_paired_ttest_rejects_ambiguous_pairs(collection):
    # dino_vitb16 ran at (32, split 0) in both tasks: pairing by (n_train, split) is ambiguous
    with pytest.raises(ValueError, match="dino_vitb16"):
        paired_ttest(collection.df, "dino_vitb16", "resnet50", "sed")


def test_best_vs_others(collection):
    main = main_runs(collection.df)
    kitti = main[(main["task"] == "fmatrix") & (main["data"] == "kitti")]
    tests = best_vs_others(kitti, "sed")
    assert len(tests) == 3 * 3 and set(tests["best"]) == {"dino_vitb16"}
    row = tests[(tests["n_train"] == 512) & (tests["other"] == "convnext_tiny")].iloc[0]
    expected = paired_ttest(kitti[kitti["n_train"] == 512], "dino_vitb16", "convnext_tiny", "sed")
    assert row["p"] == pytest.approx(expected["p"]) and row["n"] == 3
    # the same sweep collected twice (a rerun in a second directory) gives the same tests
    twice = best_vs_others(pd.concat([kitti, kitti]), "sed")
    pd.testing.assert_frame_equal(twice, tests)


# --- figures and outputs ----------------------------------------------------------------------


def _assert_png(path: Path) -> None:
    assert path.suffix == ".png" and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == PNG_MAGIC


def test_figures_are_written(collection, tmp_path):
    df = collection.df
    curves = plot_learning_curves(df, tmp_path)
    assert len(curves) == 3 + 3 + 3  # (sed, ad, sampson) x {kitti, flyingthings} + 3 rigid metrics
    bars = plot_size_bars(df, tmp_path, "sed")
    freeze = plot_freeze_grid(df, tmp_path, "sed", pdf=True)
    cross = plot_cross_domain(df, tmp_path, "sed")
    ablation = plot_ablation(df, tmp_path, "sed")
    assert len(bars) == 3 and len(freeze) == 2 and len(cross) == 1 and len(ablation) == 1
    for path in curves + bars + cross + ablation + [p for p in freeze if p.suffix == ".png"]:
        _assert_png(path)
    pdf = [p for p in freeze if p.suffix == ".pdf"][0]
    assert pdf.read_bytes()[:4] == b"%PDF"
    assert (tmp_path / "curve_rigid_imagenette_shift_l2_px.png").is_file()
    assert (tmp_path / "crossdomain_fmatrix_kitti_to_flyingthings_stereo_sed.png").is_file()


def test_figures_skip_without_data(collection, tmp_path, capsys):
    main = main_runs(collection.df)
    assert plot_freeze_grid(main, tmp_path) == []
    assert plot_ablation(main, tmp_path) == []
    assert plot_cross_domain(main, tmp_path) == []
    assert plot_learning_curves(collection.df.iloc[0:0], tmp_path) == []
    out = capsys.readouterr().out
    for figure in ("freeze grid", "ablation", "cross-domain", "learning curves"):
        assert f"skipped {figure}" in out
    assert not list(tmp_path.iterdir())


def test_backbone_styles_follow_family(collection):
    styles = backbone_styles(collection.df)
    assert styles["dino_vitb16"]["ls"] == "-" and styles["resnet50"]["ls"] == "--"
    assert len({tuple(s["color"]) for s in styles.values()}) == len(styles)


def test_write_results_and_csv_roundtrip(sweep, collection, tmp_path):
    written = write_results(collection, tmp_path, metric="sed")
    csv = read_runs_csv(written["csv"][0])
    assert len(csv) == N_COMPLETED
    original = summary_table(main_runs(collection.df), "sed", baselines=True)
    reread = summary_table(main_runs(csv), "sed", baselines=True)
    pd.testing.assert_frame_equal(original, reread, check_index_type=False)
    markdown = written["markdown"][0].read_text()
    for text in (
        "fmatrix on kitti (stereo), test sed",
        "rigid on imagenette, test shift_l2_px",
        "freeze: ",
        "ablation: ",
        "cross-domain fmatrix: kitti → flyingthings",
        "Paired t-tests",
        "constant F",
        "zero transform",
        "1 failed",
        str(sweep.failed_dir.resolve()),
    ):
        assert text in markdown, text
    latex = written["latex"][0].read_text()
    assert latex.count(r"\begin{table}") == len([s for s in markdown.splitlines() if s.startswith("## ")])
    assert r"\textbf{" in latex and "SIFT+RANSAC" in latex
    assert len(written["figures"]) >= 14 and all(p.is_file() for p in written["figures"])


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-m", "geo_transfer.results", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_cli_writes_outputs_and_reports(sweep, tmp_path):
    out = tmp_path / "out"
    done = _run_cli(
        str(sweep.root / "multirun" / "2026-12-13"),
        str(sweep.root / "multirun" / "2026-12-14"),
        "--out",
        str(out),
        "--metric",
        "sed",
        "--pdf",
    )
    assert done.returncode == 0, done.stderr
    assert f"{N_COMPLETED} completed, 1 failed, 1 incomplete, 2 malformed" in done.stdout
    assert str(sweep.failed_dir.resolve()) in done.stdout and "backbone=broken_net data.n=32" in done.stdout
    assert str(sweep.incomplete_dir.resolve()) in done.stdout and "backbone=slow_net" in done.stdout
    assert str(out / "runs.csv") in done.stdout
    assert len(pd.read_csv(out / "runs.csv")) == N_COMPLETED
    for name in ("summary.md", "summary.tex"):
        assert (out / name).stat().st_size > 0
    pngs, pdfs = sorted(out.glob("*.png")), sorted(out.glob("*.pdf"))
    assert len(pngs) >= 14 and len(pdfs) == len(pngs)
    for path in pngs:
        _assert_png(path)


def test_cli_missing_directory(tmp_path):
    done = _run_cli(str(tmp_path / "absent"), "--out", str(tmp_path / "out"))
    assert done.returncode == 2 and "absent" in done.stderr


def test_cli_no_completed_runs(tmp_path):
    _write_run(tmp_path / "sweep" / "0", None, ["backbone=x"])
    done = _run_cli(str(tmp_path / "sweep"), "--out", str(tmp_path / "out"))
    assert done.returncode == 1 and "0 completed, 0 failed, 1 incomplete" in done.stdout
    assert (tmp_path / "out" / "summary.md").is_file()


@pytest.mark.slow
def test_notebook_runs_top_to_bottom(sweep, tmp_path, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    path = ROOT / "notebooks" / "results.ipynb"
    notebook = nbformat.read(path, as_version=4)
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code")
    monkeypatch.setenv("GEO_TRANSFER_SWEEP", str(sweep.root / "multirun"))
    monkeypatch.setenv("GEO_TRANSFER_RESULTS_OUT", str(tmp_path / "nb_out"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    NotebookClient(
        notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    ).execute()
    assert (tmp_path / "nb_out" / "runs.csv").is_file()
    assert list((tmp_path / "nb_out").glob("curve_*.png"))
    text = "\n".join(
        out.get("text", "")
        + str(out.get("data", {}).get("text/plain", ""))
        + str(out.get("data", {}).get("text/markdown", ""))
        for cell in notebook.cells
        for out in cell.get("outputs", [])
    )
    assert f"{N_COMPLETED} completed" in text and "dino_vitb16" in text


def test_init_curves_one_line_per_initialization(tmp_path):
    from geo_transfer.results.figures import plot_init_curves

    root = tmp_path / "sweep"
    for i, (pretrained, n) in enumerate((p, n) for p in (True, False) for n in (32, 128)):
        sed = (1.0 if pretrained else 2.0) * (32 / n) ** 0.5
        record = _record("fmatrix", "sample", "stereo", "resnet50", n, 0, {"sed": sed}, {"constant": {"sed": 3.0}},
                         weights={"pretrained": pretrained})
        record["overrides"] = [*record["overrides"], f"backbone.pretrained={pretrained}"]
        _write_run(root / str(i), record, record["overrides"])
    df = collect_runs(root).df
    assert sorted(df["pretrained"].tolist()) == [False, False, True, True]
    paths = plot_init_curves(df, tmp_path / "fig", "sed")
    assert [p.name for p in paths] == ["init_fmatrix_sample_stereo_sed.png"]
    _assert_png(paths[0])
    # without a random-init twin there is nothing to compare: skipped, no file
    assert plot_init_curves(df[df["pretrained"]], tmp_path / "none", "sed") == []


def test_a_record_names_its_backbone_or_its_baseline(tmp_path):
    """A baseline evaluation (``backbone`` null, ``baseline`` set) is a valid record; one that names neither is
    malformed, and the message says what it lacks."""
    record = {"task": "rigid", "data": "sample", "n_train": 8, "test": {"shift_l2_px": 7.0}}
    for name, fields in (("zero", {"backbone": None, "baseline": "zero"}), ("neither", {"backbone": None})):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps({**record, **fields}))
    collection = collect_runs([tmp_path])
    assert list(collection.df["baseline"]) == ["zero"]
    (malformed,) = collection.malformed
    assert malformed.path.parent.name == "neither"
    assert "missing required key(s) backbone (or baseline, for a baseline evaluation)" in malformed.error

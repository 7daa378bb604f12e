"""The paper's own numbers beside a sweep's (``python -m geo_transfer.results SWEEP --paper``).

The reference data (``geo_transfer/results/paper_tables.yaml``) is compared with the paper's LaTeX source in
tests/test_paper_tex.py; here its structure is checked, and its use. Tiny sweeps are written through
:class:`geo_transfer.run.record.RunRecord`, as training writes them, with values chosen so that means, standard
deviations, ratios and the spread flag can be worked out by hand. A sweep trained on the KITTI slice under
``protocol=authors`` is compared at the end.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from geo_transfer.errors import DataError
from geo_transfer.results import collect_runs
from geo_transfer.results.__main__ import main
from geo_transfer.results.paper import (
    PAPER_FILE,
    compare_with_paper,
    load_paper_tables,
    paper_markdown,
    per_split,
)
from geo_transfer.run.record import RunRecord

from conftest import compose

ROOT = Path(__file__).resolve().parents[1]

# tab:ablation in the paper's order: rows = the encoder's inputs, columns = the features, shift (px) and angle (deg)
# in every cell: 4 x 4 x 2 = 32 values.
ABLATION_INPUTS = ("both_hadamard", "both", "transformed", "hadamard")
ABLATION_FEATURES = ("spatial", "gap", "conv", "cls")
# tab:prev's earlier methods, quoted from other work, and the row our 224-crop SIFT + RANSAC stands beside
EARLIER = ["DeepF", "SIFT + RANSAC", "OA", "RoMa"]


# --- the reference data -----------------------------------------------------------------------------------------


def test_reference_data_has_the_papers_cells():
    tables = load_paper_tables()
    assert list(tables) == ["tab:models", "tab:prev", "tab:ablation"]  # the paper's order
    models, prev, ablation = tables.values()
    assert len(models.values) == 7 and len(prev.values) == 12 and len(ablation.values) == 32
    # every value entered, every table compared with the paper's text (tests/test_paper_tex.py)
    assert all(v.printed is not None for t in tables.values() for v in t.values)
    assert all(t.checked and t.header for t in tables.values())
    # every value says where it stands in the paper's table
    assert prev.values[0].where == "tab:prev, row DeepF, SED"
    assert [(v.row, v.column, v.metric.key) for v in ablation.values] == [
        (i, f, m) for i in ABLATION_INPUTS for f in ABLATION_FEATURES for m in ("shift", "angle")
    ]
    assert ablation.rows == ("inputs", ABLATION_INPUTS) and ablation.columns == ("features", ABLATION_FEATURES)
    assert ablation.row_labels[0] == "Original, Transformed, Hadamard" and ablation.column_labels[0] == "Spatial patches"
    # what each table is compared with: the authors' point-pooled SED, the rigid errors, the counted parameters
    assert prev.metrics["sed"].column == "test_sed_pooled"
    assert {m.column for m in ablation.metrics.values()} == {"test_shift_l2_px", "test_angle_mae_deg"}
    assert models.metrics["params"].column == "params" and models.metrics["params"].scale == 1e-6
    # tab:prev selects the authors' ratio, the largest size under both protocols; the paper's pairs are printed beside
    assert prev.where["ratio"] == 0.2 and "n_train" not in prev.where and prev.paper_n_train == 2166
    assert prev.where["pairing"] == "stereo" and ablation.per_size
    # earlier methods geo_transfer does not run are kept as the paper's facts, without a counterpart; the starred
    # SIFT + RANSAC (the paper's training scheme) stands beside our baseline on the same 224 x 224 crops
    assert [v.row for v in prev.values if not v.counterpart] == EARLIER
    assert [(v.row, v.baseline) for v in prev.values if v.baseline] == [("SIFT + RANSAC *", "sift_ransac")]
    assert all(v.note for v in prev.values if v.row.startswith("SIFT"))


def test_registry_holds_the_same_parameter_counts():
    from geo_transfer.models.backbones import BACKBONES, PAPER_BACKBONES

    models = load_paper_tables()["tab:models"]
    counts = {v.match["backbone"]: v for v in models.values}
    assert sorted(counts) == sorted(PAPER_BACKBONES)
    for name, value in counts.items():
        assert abs(BACKBONES[name].paper_params / 1e6 - value.value) <= value.rounding, name


def test_reference_data_ships_with_the_package():
    pyproject = (ROOT / "pyproject.toml").read_text()  # (tomllib is Python 3.11+; the project supports 3.10)
    section = pyproject[pyproject.index("[tool.setuptools.package-data]") :]
    assert re.search(rf'^"geo_transfer.results" = \[[^]]*"{PAPER_FILE.name}"', section, flags=re.M)
    assert PAPER_FILE.parent == ROOT / "geo_transfer" / "results" and PAPER_FILE.is_file()


def test_rounding_is_half_the_last_printed_digit():
    tables = load_paper_tables()
    rounding = {v.printed: v.rounding for t in tables.values() for v in t.values if v.printed}
    assert rounding["0.19"] == pytest.approx(0.005) and rounding["0.116"] == pytest.approx(0.0005)
    assert rounding["118.66"] == pytest.approx(0.005) and rounding["60"] == pytest.approx(0.5)
    assert rounding["54.1"] == pytest.approx(0.05)


def _edited_file(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(PAPER_FILE.read_text())
    edit(data["tables"])
    path = tmp_path / "paper_tables.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True, sort_keys=False))
    return path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t["tab:prev"]["cells"][0].update(sed=0.19), r"tab:prev, cell 1, sed: write the value as printed"),
        (lambda t: t["tab:prev"]["cells"][2].update(sed="0.4x"), r"tab:prev, cell 3, sed: '0.4x' is not a number"),
        (lambda t: t["tab:models"]["cells"][1].update(backbone_name="x"), r"'backbone_name' is not a column"),
        (lambda t: t["tab:ablation"]["cells"][0].update(inputs="stacked"), r"inputs=stacked is not in the table"),
        (lambda t: t["tab:prev"]["cells"][1].update(row="CLIP-ViT-B/32"), r"a second cell at row 'CLIP-ViT-B/32'"),
        (lambda t: t["tab:prev"]["metrics"]["sed"].update(column="sed_pooled"), r"should be test_<metric> or params"),
        (lambda t: t["tab:models"].pop("provenance"), r"tab:models: missing field\(s\) provenance"),
        (lambda t: t["tab:prev"]["cells"][3].update(sed=None), r"tab:prev, cell 4, sed: no value, but the table is "
                                                               r"checked"),
        (lambda t: t["tab:prev"]["where"].update(n_train=2166), r"paper_n_train should be a number of pairs"),
        (lambda t: t["tab:ablation"]["rows"]["labels"].pop(), r"rows: 3 labels for 4 rows"),
        (lambda t: t["tab:ablation"]["header"].pop(), r"header has 4 cells"),
        (lambda t: t["tab:models"].update(header="Model"), r"header should be the paper's heading row"),
    ],
)
def test_malformed_reference_data_is_named(tmp_path, edit, message):
    path = _edited_file(tmp_path, edit)
    with pytest.raises(DataError, match=message) as err:
        load_paper_tables(path)
    assert str(path) in str(err.value)


def test_missing_reference_file_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match="nowhere.yaml"):
        load_paper_tables(tmp_path / "nowhere.yaml")


# --- a tiny sweep beside the paper ------------------------------------------------------------------------------

KITTI = dict(task="fmatrix", data="kitti", pairing="stereo", ratio=0.2, n_train=2552)  # our pool at ratio 0.2
RIGID = dict(task="rigid", data="imagenette", pairing=None, backbone="clip_vitb32")
# sed_pooled per split: CLIP-ViT-B/32 0.18, 0.20, 0.22 (mean 0.20, std 0.02: 0.19 is within);
# DINO-ViT-B/16 0.30, 0.32, 0.34 (mean 0.32, std 0.02: 0.14 is not).
CLIP_SED, DINO_SED = (0.18, 0.20, 0.22), (0.30, 0.32, 0.34)
SIFT_SED = (11.0, 12.0, 13.0)  # per split; every backbone's record repeats its split's value


class Sweep:
    def __init__(self, root: Path):
        self.root, self.count = root, 0

    def add(self, backbone: str | None = None, split: int = 0, test: dict | None = None, **fields) -> None:
        record = dict(
            family="vit", split=split, seed=split, freeze_blocks=0, frozen=False, finetune="full",
            encoder={"inputs": "both", "features": "conv"}, source=None, zero_shot=False,
            weights={"pretrained": True}, params={"backbone": 88_150_000, "trainable": 1, "total": 2},
        )  # fmt: skip
        record.update(fields, backbone=backbone, test=test or {})
        RunRecord(**record).write(self.root / str(self.count))
        self.count += 1


def make_sweep(root: Path) -> Sweep:
    sweep = Sweep(root)
    for split, (clip, dino, sift) in enumerate(zip(CLIP_SED, DINO_SED, SIFT_SED, strict=True)):
        sift_block = {"sift_ransac": {"sed": 99.0, "sed_pooled": sift}}
        sweep.add("clip_vitb32", split, {"sed": 5.0, "sed_pooled": clip}, baselines=sift_block, **KITTI)
        sweep.add("dino_vitb16", split, {"sed": 5.0, "sed_pooled": dino}, baselines=sift_block,
                  params={"backbone": 85_798_656}, **KITTI)
    # a second run of split 0 (a rerun elsewhere): averaged with the first, so split 0 still counts once
    sweep.add("dino_vitb16", 0, {"sed_pooled": DINO_SED[0]}, params={"backbone": 85_798_656}, **KITTI)
    # ResNet-152 at a smaller size only; CLIP-RN101 reports the per-pair sed only (a record without sed_pooled)
    sweep.add("resnet152", 0, {"sed_pooled": 1.0}, family="cnn", params={"backbone": 60_192_808},
              **{**KITTI, "ratio": 0.004, "n_train": 55})
    sweep.add("clip_rn101", 0, {"sed": 0.3}, family="cnn", **KITTI)
    # a frozen run of CLIP-ViT-B/32 is another setting and stays out of tab:prev
    sweep.add("clip_vitb32", 0, {"sed_pooled": 9.0}, freeze_blocks=8, **KITTI)
    # the ablation: two inputs x two features at 1048 pairs, two splits
    for inputs in ("both", "hadamard"):
        for features in ("conv", "gap"):
            for split in (0, 1):
                shift = 3.0 + (inputs == "hadamard") + 0.5 * (features == "gap") + 0.2 * split
                sweep.add(split=split, test={"shift_l2_px": shift, "angle_mae_deg": shift / 4},
                          encoder={"inputs": inputs, "features": features}, n_train=1048, **RIGID)
    return sweep


def _table_row(text: str, first: str) -> list[str]:
    """The cells of the Markdown row whose first cell is ``first``."""
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] == first:
            return cells
    raise AssertionError(f"no row {first!r} in:\n{text}")


def _section(text: str, label: str) -> str:
    start = text.index(f"## {label}:")
    end = text.find("\n## ", start + 1)
    return text[start : end if end > 0 else None]


def test_cli_prints_the_papers_values_beside_the_sweeps(tmp_path, capsys):
    make_sweep(tmp_path / "sweep")
    assert main([str(tmp_path / "sweep"), "--paper"]) == 0
    out = capsys.readouterr().out
    assert "mean ± sample std over splits" in out and "at most std + r, r being half a unit of the paper's last " \
        "printed digit" in out
    prev = _section(out, "tab:prev")
    assert "SED is compared with test `sed_pooled`" in prev and "values: checked against the paper's text" in prev
    assert "setting: task=fmatrix, data=kitti, pairing=stereo, ratio=0.2," in prev
    assert "training size: the paper's runs had 2166 pairs" in prev and "- SIFT + RANSAC *: the caption marks" in prev
    header = _table_row(prev, "row")
    assert header == ["row", "n_train (ours)", "n_train (paper)", "paper", "ours (mean ± std)", "splits",
                      "ours/paper", "within"]
    clip = np.array(CLIP_SED)
    assert _table_row(prev, "CLIP-ViT-B/32") == [
        "CLIP-ViT-B/32", "2552", "2166", "0.19", "0.200 ± 0.020", "3", f"{clip.mean() / 0.19:#.4g}", "yes"
    ]  # fmt: skip
    dino = np.array(DINO_SED)
    assert _table_row(prev, "DINO-ViT-B/16") == [
        "DINO-ViT-B/16", "2552", "2166", "0.14", "0.320 ± 0.020", "3", f"{dino.mean() / 0.14:#.4g}", "no"
    ]  # fmt: skip
    # the baseline counts each test set (split) once, though every backbone's record carries it
    sift = np.array(SIFT_SED)
    assert _table_row(prev, "SIFT + RANSAC *")[3:] == ["6.82", "12.0 ± 1.0", "3", f"{sift.mean() / 6.82:#.4g}", "no"]
    # every cell the sweep lacks is listed, with why
    missing = [line for line in prev.splitlines() if line.startswith("- missing")]
    assert any("Resnet-152 [paper 0.43]: no run at ratio=0.2 (runs at ratio 0.004)" in m for m in missing)
    assert any("CLIP-RES-101 [paper 0.26]: the runs report no test_sed_pooled" in m for m in missing)
    assert any("CLIP-ViT-B/16 [paper 0.17], EfficientNetV2-M [paper 0.24], CLIP-RES-50X4 [paper 0.24]: no run with "
               "its backbone" in m for m in missing)
    assert any("DeepF [paper 118.66], SIFT + RANSAC [paper 10.88], OA [paper 0.72], RoMa [paper 0.116]: no "
               "counterpart" in m for m in missing)
    shown = len(re.findall(r"^\| (?!row|---)", prev, flags=re.M))
    listed = sum(int(re.match(r"- missing \((\d+) of 12 cells\)", m).group(1)) for m in missing)
    assert shown == 3 and shown + listed == 12  # nothing silently dropped
    models = _section(out, "tab:models")
    assert _table_row(models, "DINO-ViT-B/16")[2:] == ["85.8", "85.8 ± 0.0", "3", f"{85.798656 / 85.8:#.4g}", "yes"]
    assert _table_row(models, "ResNet-152")[2:] == ["60", "60.2", "1", f"{60.192808 / 60:#.4g}", "yes"]
    assert not (tmp_path / "out").exists()  # without --out nothing is written


def test_ablation_in_the_papers_layout(tmp_path, capsys):
    make_sweep(tmp_path / "sweep")
    assert main([str(tmp_path / "sweep"), "--paper"]) == 0
    ablation = _section(capsys.readouterr().out, "tab:ablation")
    assert "shift error (px), n_train=1048:" in ablation and "angle error (deg), n_train=1048:" in ablation
    shift = ablation[ablation.index("shift error (px), n_train=1048:") : ablation.index("angle error (deg), n_train")]
    assert _table_row(shift, "inputs \\ features") == ["inputs \\ features", *ABLATION_FEATURES]
    rows = [line.split("|")[1].strip() for line in shift.splitlines() if line.startswith("| ") and "\\" not in line]
    assert rows == list(ABLATION_INPUTS)
    assert "inputs (rows): both_hadamard = Original, Transformed, Hadamard; both = Original, Transformed;" in ablation
    assert "features (columns): spatial = Spatial patches; gap = GAP; conv = Convolution; cls = CLS" in ablation
    # hadamard / gap: shifts 4.5 and 4.7 over the two splits (paper 1.05); hadamard / conv: 4.0, 4.2 (paper 1.78)
    gap = np.array([4.5, 4.7])
    expected = f"{gap.mean():.2f} ± {gap.std(ddof=1):.2f} (paper 1.05, ×{gap.mean() / 1.05:#.4g}, within: no)"
    conv = f"4.10 ± 0.14 (paper 1.78, ×{4.1 / 1.78:#.4g}, within: no)"
    assert _table_row(shift, "hadamard") == ["hadamard", "— (paper 0.99)", expected, conv, "— (paper 1.54)"]
    assert _table_row(shift, "transformed") == ["transformed", *(f"— (paper {v})" for v in ("0.81", "0.92", "0.83",
                                                                                              "1.36"))]
    assert "missing (4 of 16 cells): both / spatial [paper 0.79 / 0.56], both / cls [paper 1.12 / 1.32], hadamard / " \
           "spatial [paper 0.99 / 0.52], hadamard / cls [paper 1.54 / 1.16]: no run with its features (the runs have " \
           "features conv, gap)" in ablation
    assert "missing (8 of 16 cells): both_hadamard / spatial [paper 0.79 / 0.52]," in ablation


def test_grid_cells_show_ratio_and_spread_once_values_are_entered(tmp_path):
    def enter(tables):
        for cell in tables["tab:ablation"]["cells"]:
            cell.update(shift="3.2", angle="0.90")

    tables = load_paper_tables(_edited_file(tmp_path, enter))
    make_sweep(tmp_path / "sweep")
    [_, _, ablation] = compare_with_paper(collect_runs(tmp_path / "sweep").df, tables)
    at = {(c.value.row, c.value.column, c.value.metric.key): c for c in ablation.cells}
    both_conv = at[("both", "conv", "shift")]  # shifts 3.0, 3.2: mean 3.1, std 0.141
    assert both_conv.ours == pytest.approx((3.0, 3.2)) and both_conv.within is True
    assert both_conv.ratio == pytest.approx(3.1 / 3.2)
    assert at[("hadamard", "gap", "shift")].within is False  # mean 4.6 ± 0.14 vs 3.2
    angle = at[("both", "conv", "angle")]  # angles 0.75, 0.80: mean 0.775 ± 0.035, 0.90 outside
    assert angle.within is False and angle.mean == pytest.approx(0.775)
    text = paper_markdown([ablation])
    assert _table_row(text, "both")[3] == "3.10 ± 0.14 (paper 3.2, ×0.9688, within: yes)"  # the conv column


def test_within_counts_the_papers_rounding(tmp_path):
    sweep = Sweep(tmp_path)
    sweep.add("clip_vitb32", 0, {"sed_pooled": 0.195}, **KITTI)  # one split: the rounding of 0.19 alone
    sweep.add("dino_vitb16", 0, {"sed_pooled": 0.146}, **KITTI)  # 0.14 stands for [0.135, 0.145]
    [_, prev, _] = compare_with_paper(collect_runs(tmp_path).df)
    within = {c.value.row: c.within for c in prev.compared}
    assert within == {"CLIP-ViT-B/32": True, "DINO-ViT-B/16": False}


def test_per_split_averages_runs_of_a_split_first(tmp_path):
    make_sweep(tmp_path / "sweep")
    df = collect_runs(tmp_path / "sweep").df
    dino = df[(df["backbone"] == "dino_vitb16") & (df["freeze_blocks"] == 0)]
    assert len(dino) == 4 and per_split(dino, "test_sed_pooled") == pytest.approx(DINO_SED)


def test_cli_writes_markdown_and_latex(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("geo_transfer.results.report.plot_all", lambda *args: {})  # figures: tests/test_results.py
    make_sweep(tmp_path / "sweep")
    out = tmp_path / "out"
    assert main([str(tmp_path / "sweep"), "--out", str(out), "--paper"]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out / 'paper.md'}, {out / 'paper.tex'}" in printed
    assert (out / "summary.md").is_file() and (out / "runs.csv").is_file()
    markdown = (out / "paper.md").read_text()
    assert markdown in printed  # the file holds what was printed
    latex = (out / "paper.tex").read_text()
    # one float per grid: tab:prev, tab:models, and shift and angle of the ablation at its one size
    assert latex.count(r"\begin{table}") == 4
    for label in ("tab:paper-prev", "tab:paper-ablation-1", "tab:paper-ablation-2", "tab:paper-models"):
        assert rf"\label{{{label}}}" in latex
    assert r"CLIP-ViT-B/32 & 2552 & 2166 & 0.19 & 0.200 $\pm$ 0.020 & 3 &" in latex
    body = [line for line in latex.splitlines() if not line.startswith("%")]
    assert all(line.isascii() for line in body), [line for line in body if not line.isascii()]


def test_without_runs_every_cell_is_missing(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), "--paper"]) == 1
    out = capsys.readouterr().out
    assert "missing (8 of 12 cells): SIFT + RANSAC * [paper 6.82], CLIP-ViT-B/32 [paper 0.19]," in out
    assert "RoMa [paper 0.116]: no counterpart" in out and "missing (7 of 7 cells): ResNet-152 [paper 60]," in out
    assert "missing (16 of 16 cells): both_hadamard / spatial [paper 0.79 / 0.52]," in out
    assert out.count(": no completed runs") == 3
    assert out.count("None of its cells is in this sweep.") == 2  # tab:prev, tab:models; the ablation keeps its grid


def test_out_is_required_without_paper(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([str(tmp_path)])
    assert exit_.value.code == 2 and "--out is required" in capsys.readouterr().err


def test_ablation_without_a_paper_size_is_compared_at_each_size(tmp_path):
    sweep = Sweep(tmp_path)
    for n, shift in ((64, 6.0), (1048, 3.0)):
        sweep.add(split=0, test={"shift_l2_px": shift, "angle_mae_deg": 1.0}, n_train=n, **RIGID)
    [_, _, ablation] = compare_with_paper(collect_runs(tmp_path).df)
    assert sorted({c.n_train for c in ablation.cells}) == [64, 1048] and len(ablation.cells) == 2 * 32
    both_conv = {c.n_train: c.ours for c in ablation.compared if c.value.metric.key == "shift"}
    assert both_conv == {64: (6.0,), 1048: (3.0,)}
    text = paper_markdown([ablation])
    for title in ("shift error (px), n_train=64:", "angle error (deg), n_train=64:", "shift error (px), n_train=1048:"):
        assert title in text
    # each missing cell is named once per size: 6 + 24 of the 32 (16 places x 2 sizes), both / conv compared
    assert "missing (6 of 32 cells): both / spatial at n_train=64 [paper 0.79 / 0.56], both / spatial at " \
           "n_train=1048 [paper 0.79 / 0.56], both / gap at n_train=64 [paper 0.92 / 0.68]," in text
    assert "missing (24 of 32 cells): both_hadamard / spatial at n_train=64 [paper 0.79 / 0.52]," in text


def test_a_baseline_row_needs_no_pretrained_backbone(tmp_path):
    """The starred SIFT + RANSAC row reads the baseline every model record carries, whatever model trained: the
    models' settings (weights, freezing, encoder) do not select it, the data setting and the ratio do."""
    sweep = Sweep(tmp_path)
    for ratio, split, sift in ((0.2, 0, 9.0), (0.2, 1, 11.0), (0.1, 0, 50.0)):
        sweep.add("tiny_resnet", split, {"sed_pooled": 3.0}, baselines={"sift_ransac": {"sed_pooled": sift}},
                  family="cnn", weights={"pretrained": False}, **{**KITTI, "ratio": ratio, "n_train": 8})
    [_, prev, _] = compare_with_paper(collect_runs(tmp_path).df)
    [sift] = prev.compared
    assert (sift.value.row, sift.ours, sift.sizes) == ("SIFT + RANSAC *", (9.0, 11.0), (8,))  # ratio 0.1 left out
    assert sift.within is False and sift.mean == pytest.approx(10.0)  # 6.82 is 3.18 below, std 1.41
    reasons = {c.value.row: c.reason for c in prev.missing}
    assert reasons["CLIP-ViT-B/32"] == "no run with its backbone (the runs have backbone tiny_resnet)"
    assert reasons["SIFT + RANSAC"] == "no counterpart in geo_transfer"


@pytest.mark.slow
@pytest.mark.realdata
def test_a_tiny_authors_kitti_sweep_beside_tab_prev(shared_data, tmp_path, monkeypatch, capsys):
    """A protocol=authors kitti_grid sweep on the KITTI slice (tiny_resnet, two steps, one test pass): the
    tab:prev rows the sweep can fill are filled, the paper's 2166 pairs printed beside ours, every other row named
    with its reason."""
    from test_prepare import slice_overrides

    from geo_transfer.run.training import train

    monkeypatch.setenv("GEO_TRANSFER_CACHE", str(tmp_path / "cache"))
    for ratio in (0.2, 0.1):
        cfg = compose(["experiment=kitti_grid", "backbone=tiny_resnet", *slice_overrides(shared_data / "kitti_odometry"),
                       f"data.ratio={ratio}", "data.split=0", "data.n_splits=2", "trainer=cpu", "logger=none",
                       "data.num_workers=0", "data.batch_size=4", "trainer.enable_progress_bar=false",
                       "budget.mode=steps", "trainer.max_steps=2", "trainer.val_check_interval=2", "panel_pairs=0",
                       "test.passes=1", "test.baseline_names=[sift_ransac]"], tmp_path / f"ratio={ratio}")
        assert cfg.protocol == "authors"
        train(cfg)
    assert main([str(tmp_path), "--paper"]) == 0
    prev = _section(capsys.readouterr().out, "tab:prev")
    row = _table_row(prev, "SIFT + RANSAC *")
    runs = collect_runs(tmp_path).df
    ours = runs.loc[runs["ratio"] == 0.2, "sift_ransac_sed_pooled"].iloc[0]
    assert row[1:5] == ["8", "2166", "6.82", f"{ours:.3g}"]  # max(8, int(21 * 0.2)) pairs of the 21-frame slice
    assert "CLIP-ViT-B/32 [paper 0.19], CLIP-ViT-B/16 [paper 0.17]" in prev
    assert "no run with its backbone (the runs have backbone tiny_resnet)" in prev

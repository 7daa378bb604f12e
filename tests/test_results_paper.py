"""The paper's own numbers beside a sweep's (``python -m geo_transfer.results SWEEP --paper``).

The reference data (``geo_transfer/results/paper_tables.yaml``) is checked against a second, independent entry
of the same numbers below: every value with the table, row and column it comes from. Tiny sweeps are written
through :class:`geo_transfer.run.record.RunRecord`, as training writes them, with values chosen so that means, standard
deviations, ratios and the spread flag can be worked out by hand.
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

ROOT = Path(__file__).resolve().parents[1]

# Where each number comes from, entered a second time by hand: (table, row) -> value as printed.
# tab:prev: KITTI stereo, test SED at the largest training size (2166 pairs), one SED column; one row per method.
TAB_PREV = {
    "CLIP-ViT-B/32": "0.19",   # row CLIP-ViT-B/32, column SED
    "CLIP-ViT-B/16": "0.17",   # row CLIP-ViT-B/16, column SED
    "ResNet-152": "0.43",      # row ResNet-152, column SED
    "DINO-ViT-B/16": "0.14",   # row DINO-ViT-B/16, column SED
    "EfficientNetV2-M": "0.24",  # row EfficientNetV2-M, column SED
    "CLIP-RN50x4": "0.24",     # row CLIP-RN50x4, column SED
    "CLIP-RN101": "0.26",      # row CLIP-RN101, column SED
    "SIFT+RANSAC": "10.88",    # row SIFT+RANSAC (earlier methods), column SED
    "DeepF": "118.66",         # row DeepF (earlier methods), column SED
    "OA": "0.72",              # row OA (earlier methods), column SED
    "RoMa": "0.116",           # row RoMa (earlier methods), column SED
}
# tab:models: one row per backbone, column "parameters" (millions).
TAB_MODELS = {
    "ResNet-152": "60",
    "EfficientNetV2-M": "54.1",
    "CLIP-RN101": "56.4",
    "CLIP-RN50x4": "87.2",
    "CLIP-ViT-B/32": "88.2",
    "CLIP-ViT-B/16": "86.5",
    "DINO-ViT-B/16": "85.8",
}
# tab:ablation: CLIP-ViT-B/32, rigid; rows = the encoder's inputs, columns = the features, shift (px) and angle
# (deg) in every cell: 4 x 4 x 2 = 32 values, none entered yet.
ABLATION_INPUTS = ("both", "transformed", "both_hadamard", "hadamard")
ABLATION_FEATURES = ("conv", "spatial", "gap", "cls")


# --- the reference data -----------------------------------------------------------------------------------------


def test_reference_data_has_the_papers_cells():
    tables = load_paper_tables()
    assert list(tables) == ["tab:prev", "tab:ablation", "tab:models"]
    prev, ablation, models = tables.values()
    assert len(prev.values) == 11 and len(models.values) == 7 and len(ablation.values) == 32
    assert {v.row: v.printed for v in prev.values} == TAB_PREV
    assert {v.row: v.printed for v in models.values} == TAB_MODELS
    # every value says where it stands in the paper's table
    assert prev.values[0].where == "tab:prev, row CLIP-ViT-B/32, SED"
    assert [(v.row, v.column, v.metric.key) for v in ablation.values] == [
        (i, f, m) for i in ABLATION_INPUTS for f in ABLATION_FEATURES for m in ("shift", "angle")
    ]
    assert all(v.printed is None for v in ablation.values)  # the layout only, so far
    assert ablation.rows == ("inputs", ABLATION_INPUTS) and ablation.columns == ("features", ABLATION_FEATURES)
    # what each table is compared with: the authors' point-pooled SED, the rigid errors, the counted parameters
    assert prev.metrics["sed"].column == "test_sed_pooled"
    assert {m.column for m in ablation.metrics.values()} == {"test_shift_l2_px", "test_angle_mae_deg"}
    assert models.metrics["params"].column == "params" and models.metrics["params"].scale == 1e-6
    assert prev.where["n_train"] == 2166 and prev.where["pairing"] == "stereo" and ablation.per_size
    # none of these values has been compared with the paper's text yet (checking one means editing this test)
    assert not any(t.checked for t in tables.values())
    # earlier methods geo_transfer does not run are kept as the paper's facts, without a counterpart
    assert [v.row for v in prev.values if not v.counterpart] == ["DeepF", "OA", "RoMa"]
    assert [v.baseline for v in prev.values if v.baseline] == ["sift_ransac"]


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

KITTI = dict(task="fmatrix", data="kitti", pairing="stereo", n_train=2166)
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
              **{**KITTI, "n_train": 32})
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
    assert "SED is compared with test `sed_pooled`" in prev and "NOT yet checked" in prev
    header = _table_row(prev, "row")
    assert header == ["row", "n_train", "paper", "ours (mean ± std)", "splits", "ours/paper", "within"]
    clip = np.array(CLIP_SED)
    assert _table_row(prev, "CLIP-ViT-B/32") == [
        "CLIP-ViT-B/32", "2166", "0.19", "0.200 ± 0.020", "3", f"{clip.mean() / 0.19:#.4g}", "yes"
    ]  # fmt: skip
    dino = np.array(DINO_SED)
    assert _table_row(prev, "DINO-ViT-B/16") == [
        "DINO-ViT-B/16", "2166", "0.14", "0.320 ± 0.020", "3", f"{dino.mean() / 0.14:#.4g}", "no"
    ]  # fmt: skip
    # the baseline counts each test set (split) once, though every backbone's record carries it
    sift = np.array(SIFT_SED)
    assert _table_row(prev, "SIFT+RANSAC")[2:] == ["10.88", "12.0 ± 1.0", "3", f"{sift.mean() / 10.88:#.4g}", "no"]
    # every cell the sweep lacks is listed, with why
    missing = [line for line in prev.splitlines() if line.startswith("- missing")]
    assert any("ResNet-152 [paper 0.43]: no run at n_train=2166 (runs at n_train 32)" in m for m in missing)
    assert any("CLIP-RN101 [paper 0.26]: the runs report no test_sed_pooled" in m for m in missing)
    assert any("CLIP-ViT-B/16 [paper 0.17], EfficientNetV2-M [paper 0.24], CLIP-RN50x4 [paper 0.24]: no run with its "
               "backbone" in m for m in missing)
    assert any("DeepF [paper 118.66], OA [paper 0.72], RoMa [paper 0.116]: no counterpart" in m for m in missing)
    shown = len(re.findall(r"^\| (?!row|---)", prev, flags=re.M))
    listed = sum(int(re.match(r"- missing \((\d+) of 11 cells\)", m).group(1)) for m in missing)
    assert shown == 3 and shown + listed == 11  # nothing silently dropped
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
    # hadamard / gap: shifts 4.5 and 4.7 over the two splits
    expected = f"{np.mean([4.5, 4.7]):.2f} ± {np.std([4.5, 4.7], ddof=1):.2f} (paper: not entered)"
    assert _table_row(shift, "hadamard") == ["hadamard", "4.10 ± 0.14 (paper: not entered)", "—", expected, "—"]
    assert _table_row(shift, "transformed") == ["transformed", "—", "—", "—", "—"]
    assert "missing (4 of 16 cells): both / spatial, both / cls, hadamard / spatial, hadamard / cls: no run with its " \
           "features (the runs have features conv, gap)" in ablation
    assert "missing (8 of 16 cells): transformed / conv," in ablation


def test_grid_cells_show_ratio_and_spread_once_values_are_entered(tmp_path):
    def enter(tables):
        for cell in tables["tab:ablation"]["cells"]:
            cell.update(shift="3.2", angle="0.90")

    tables = load_paper_tables(_edited_file(tmp_path, enter))
    make_sweep(tmp_path / "sweep")
    [_, ablation, _] = compare_with_paper(collect_runs(tmp_path / "sweep").df, tables)
    at = {(c.value.row, c.value.column, c.value.metric.key): c for c in ablation.cells}
    both_conv = at[("both", "conv", "shift")]  # shifts 3.0, 3.2: mean 3.1, std 0.141
    assert both_conv.ours == pytest.approx((3.0, 3.2)) and both_conv.within is True
    assert both_conv.ratio == pytest.approx(3.1 / 3.2)
    assert at[("hadamard", "gap", "shift")].within is False  # mean 4.6 ± 0.14 vs 3.2
    angle = at[("both", "conv", "angle")]  # angles 0.75, 0.80: mean 0.775 ± 0.035, 0.90 outside
    assert angle.within is False and angle.mean == pytest.approx(0.775)
    text = paper_markdown([ablation])
    assert "| both | 3.10 ± 0.14 (paper 3.2, ×0.9688, within: yes) |" in text


def test_within_counts_the_papers_rounding(tmp_path):
    sweep = Sweep(tmp_path)
    sweep.add("clip_vitb32", 0, {"sed_pooled": 0.195}, **KITTI)  # one split: the rounding of 0.19 alone
    sweep.add("dino_vitb16", 0, {"sed_pooled": 0.146}, **KITTI)  # 0.14 stands for [0.135, 0.145]
    [prev, *_] = compare_with_paper(collect_runs(tmp_path).df)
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
    assert r"CLIP-ViT-B/32 & 2166 & 0.19 & 0.200 $\pm$ 0.020 & 3 &" in latex
    body = [line for line in latex.splitlines() if not line.startswith("%")]
    assert all(line.isascii() for line in body), [line for line in body if not line.isascii()]


def test_without_runs_every_cell_is_missing(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), "--paper"]) == 1
    out = capsys.readouterr().out
    assert "missing (8 of 11 cells): CLIP-ViT-B/32 [paper 0.19]," in out and "RoMa [paper 0.116]: no counterpart" in out
    assert "missing (16 of 16 cells): both / conv," in out and "missing (7 of 7 cells): ResNet-152 [paper 60]," in out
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
    [_, ablation, _] = compare_with_paper(collect_runs(tmp_path).df)
    assert sorted({c.n_train for c in ablation.cells}) == [64, 1048] and len(ablation.cells) == 2 * 32
    both_conv = {c.n_train: c.ours for c in ablation.compared if c.value.metric.key == "shift"}
    assert both_conv == {64: (6.0,), 1048: (3.0,)}
    text = paper_markdown([ablation])
    for title in ("shift error (px), n_train=64:", "angle error (deg), n_train=64:", "shift error (px), n_train=1048:"):
        assert title in text
    # each missing cell is named once per size: 6 + 24 of the 32 (16 places x 2 sizes), both / conv compared
    assert "missing (6 of 32 cells): both / spatial at n_train=64, both / spatial at n_train=1048, both / gap at " \
           "n_train=64," in text
    assert "missing (24 of 32 cells): transformed / conv at n_train=64," in text

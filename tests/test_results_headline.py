"""The headline tables of an F sweep with pose metrics, on a synthetic sweep with known numbers."""

from __future__ import annotations

import numpy as np
from test_results import _record, _write_run

from geo_transfer.results import collect_runs
from geo_transfer.results.__main__ import main
from geo_transfer.results.headline import headline_grids
from geo_transfer.results.tables import format_mean_std

BACKBONES = ("dino_vitb16", "resnet50")
SIZES, SPLITS = (32, 128), (0, 1, 2)


def value(backbone: int, n: int, split: int, metric: int) -> float:
    return (1 + backbone) * (metric + 1) * 100 / n + 0.1 * split


METRICS = ("sed", "ad", "rot_err_deg", "t_err_deg", "pose_auc@5", "pose_auc@10", "pose_auc@20")


def make_pose_sweep(root):
    k = 0
    for b, backbone in enumerate(BACKBONES):
        for n in SIZES:
            for split in SPLITS:
                test = {m: value(b, n, split, i) for i, m in enumerate(METRICS)}
                baselines = {"constant": {m: 50.0 + split for m in METRICS},
                             "sift_magsac": {"sed": 2.0 + split, "rot_err_deg": 1.0}}
                record = _record("fmatrix", "kitti", "sequential", backbone, n, split, test, baselines)
                _write_run(root / str(k), record, record["overrides"])
                k += 1


def expected(b: int, n: int, metric: int) -> str:
    vals = np.array([value(b, n, s, metric) for s in SPLITS])
    mean, std = format_mean_std(vals.mean(), vals.std(ddof=1))
    return f"{mean} ± {std}"


def test_headline_and_paper_layout_tables(tmp_path):
    make_pose_sweep(tmp_path / "sweep")
    grids = headline_grids(collect_runs([tmp_path / "sweep"]).df)
    assert [g.title for g in grids] == ["fmatrix on kitti (sequential), all metrics",
                                        "fmatrix on kitti (sequential), SED / AD per size (paper layout)"]
    head, paper = grids
    assert head.header == ["backbone", "n_train", "SED", "AD", "rot. err. (°)", "transl. err. (°)", "AUC@5°",
                           "AUC@10°", "AUC@20°"]
    rows = {(r[0], r[1]): r[2:] for r in head.rows}
    for b, backbone in enumerate(BACKBONES):
        for n in SIZES:
            assert rows[(backbone, str(n))] == [expected(b, n, i) for i in range(len(METRICS))]
    # Baselines are rows beside the backbones, per size; a metric a baseline lacks is a dash.
    assert rows[("constant F", "32")][0] == "51.0 ± 1.0"
    assert rows[("SIFT+MAGSAC++", "128")][:3] == ["3.00 ± 1.00", "—", "1.00 ± 0.00"]
    assert [r[0] for r in head.rows][-4:] == ["constant F", "constant F", "SIFT+MAGSAC++", "SIFT+MAGSAC++"]
    assert paper.header == ["backbone", "SED n=32", "AD n=32", "SED n=128", "AD n=128"]
    resnet = next(r for r in paper.rows if r[0] == "resnet50")
    assert resnet[1:] == [expected(1, 32, 0), expected(1, 32, 1), expected(1, 128, 0), expected(1, 128, 1)]


def test_results_command_writes_both_tables(tmp_path, capsys):
    make_pose_sweep(tmp_path / "sweep")
    assert main([str(tmp_path / "sweep"), "--out", str(tmp_path / "out")]) == 0
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "## fmatrix on kitti (sequential), all metrics" in md and "(paper layout)" in md
    assert md.index("all metrics") < md.index("paper layout") < md.index("test sed")
    tex = (tmp_path / "out" / "summary.tex").read_text()
    assert r"AUC@5$^\circ$" in tex and "SED n=128" in tex and "°" not in tex


def test_sweeps_without_pose_metrics_have_no_headline_table(tmp_path):
    record = _record("fmatrix", "kitti", "stereo", "resnet50", 32, 0, {"sed": 1.0, "ad": 0.1}, {})
    _write_run(tmp_path / "0", record, record["overrides"])
    assert headline_grids(collect_runs([tmp_path]).df) == []

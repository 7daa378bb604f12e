"""benchmarks/knn_features.py: the 1-NN scores against hand-counted neighbours, and the command on the real
Imagenette slice (chance levels derived from its layout: 10 classes of 2 train + 1 val photos)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from conftest import ROOT

spec = importlib.util.spec_from_file_location("knn_features", ROOT / "benchmarks" / "knn_features.py")
knn = importlib.util.module_from_spec(spec)
spec.loader.exec_module(knn)


def test_scores_are_the_hand_counted_nearest_neighbours():
    # Six points on a circle (angles in degrees), cosine similarity: each point's nearest other point by hand.
    angles = np.deg2rad([0, 10, 100, 115, 200, 290])
    features = torch.tensor(np.stack([np.cos(angles), np.sin(angles)], 1))
    labels = np.array([0, 0, 1, 2, 2, 1])
    is_val = np.array([False, True, False, True, False, False])
    # nearest: 0->1, 1->0, 2->3, 3->2, 4->3 (85 deg; 2 is 100), 5->0 (70 deg; 4 is 90)
    # same class: 0 yes, 1 yes, 2 no, 3 no, 4 yes, 5 no -> 3 / 6
    # val 1 -> train {0, 2, 4, 5}: 0 (10 deg), right; val 3 -> train: 2 (15 deg), class 1 vs 2, wrong -> 1 / 2
    assert knn.knn_scores(features, labels, is_val) == (0.5, 0.5)
    scaled = features * torch.tensor([[1.0], [3.0], [0.5], [2.0], [7.0], [1.0]])  # cosine: the scale is ignored
    assert knn.knn_scores(scaled, labels, is_val) == (0.5, 0.5)


@pytest.mark.realdata
def test_the_command_on_the_imagenette_slice(shared_data, capsys):
    root = shared_data / "imagenette2-224"
    assert knn.main(["--root", str(root), "--backbones", "tiny_vit", "--inits", "random"]) == 0
    out = capsys.readouterr().out
    assert "30 photos (10 val), 10 classes; chance: loo 0.069, val 0.100" in out  # 2 of 29 others; 1 of 10
    rows = [r for r in out.splitlines() if r.startswith("| tiny_vit (random) | block ")]
    assert len(rows) == 2 * len(knn.create_backbone("tiny_vit", pretrained=False).model.blocks)
    assert "| pixels | 32 x 32 RGB |" in out


def test_a_tree_without_train_and_val_is_one_error_line(tmp_path, capsys):
    assert knn.main(["--root", str(tmp_path), "--backbones", "tiny_vit"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "train/ and val/" in err

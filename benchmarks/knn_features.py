"""How semantic are a backbone's features? Nearest-neighbour classification of Imagenette photos
(docs/backbones.md, "Feature quality"):

    python benchmarks/knn_features.py --root ../shared/data/imagenette2-224 \\
        --backbones dinov2_vits14_imgfocus efficientnet_lite0 --inits pretrained random

Every photo of ``<root>/{train,val}/<class>/*`` is resized (shorter side) and centre-cropped to the backbone's
input side, normalized with its mean and std, and embedded; features are L2-normalized and compared by cosine
similarity. Two scores, with 1-NN: ``loo`` (leave-one-out over every photo of both folders: each photo's nearest
other photo) and ``val`` (the ``val`` photos as queries against the ``train`` photos, imagenette's split).

Features: for every backbone its output (the map average-pooled: ``map``; a ViT's CLS token: ``cls``); for a timm
ViT also every block's CLS token and average-pooled patch tokens, each through the final LayerNorm
(``block k cls`` / ``block k patches``, k from 1). ``--inits``: pretrained (default) and / or random (seed 0);
``pixels`` is the raw photo at 32 x 32. Chance is printed with the table: on the folder given, the share of same-
class photos among the other photos (``loo``) and one over the classes (``val``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from geo_transfer.data.imagenette.imagenette_datamodule import class_images, find_imagenette_root  # noqa: E402
from geo_transfer.data.pairs.images import read_image, resize, to_tensor  # noqa: E402
from geo_transfer.errors import run_command  # noqa: E402
from geo_transfer.models.backbones import create_backbone  # noqa: E402


def centre_square(img: np.ndarray, size: int) -> np.ndarray:
    """Shorter side resized to ``size``, then the centre ``size`` x ``size`` crop."""
    h, w = img.shape[:2]
    s = size / min(h, w)
    img = resize(img, (max(size, round(w * s)), max(size, round(h * s))))
    top, left = (img.shape[0] - size) // 2, (img.shape[1] - size) // 2
    return img[top:top + size, left:left + size]


def load_tree(root: str) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """The photos of ``root/{train,val}``, their class indices and whether each is a ``val`` photo."""
    root = find_imagenette_root(root)
    images, labels, is_val = [], [], []
    classes = sorted(p.name for p in (root / "train").iterdir() if p.is_dir())
    for split in ("train", "val"):
        for path in class_images(root / split):
            images.append(read_image(path))
            labels.append(classes.index(path.parent.name))
            is_val.append(split == "val")
    return images, np.array(labels), np.array(is_val)


@torch.no_grad()
def embed(backbone, images: list[np.ndarray], batch: int = 10) -> dict[str, torch.Tensor]:
    """``{feature name: (N, D)}`` for ``backbone`` (module docstring)."""
    feats: dict[str, list[torch.Tensor]] = {}
    model = backbone.model
    per_block = backbone.family == "vit" and hasattr(model, "forward_intermediates") and hasattr(model, "norm")
    for i in range(0, len(images), batch):
        x = torch.stack([to_tensor(centre_square(im, backbone.img_size), backbone.mean, backbone.std)
                         for im in images[i:i + batch]])
        out = backbone(x)
        feats.setdefault("map", []).append(out.map.mean((2, 3)))
        if out.cls is not None:
            feats.setdefault("cls", []).append(out.cls)
        if per_block:
            blocks = model.forward_intermediates(x, norm=True, output_fmt="NLC", intermediates_only=True,
                                                 return_prefix_tokens=True)
            for k, (patches, prefix) in enumerate(blocks, start=1):
                feats.setdefault(f"block {k} cls", []).append(prefix[:, 0])
                feats.setdefault(f"block {k} patches", []).append(patches.mean(1))
    return {k: torch.cat(v) for k, v in feats.items()}


def knn_scores(features: torch.Tensor, labels: np.ndarray, is_val: np.ndarray) -> tuple[float, float]:
    """``(loo, val)`` 1-NN accuracies (module docstring) of ``(N, D)`` features, cosine similarity."""
    f = F.normalize(features.double(), dim=1)
    sim = f @ f.T
    sim.fill_diagonal_(-np.inf)
    y = torch.from_numpy(labels)
    loo = (y[sim.argmax(1)] == y).double().mean().item()
    val, train = torch.from_numpy(is_val), torch.from_numpy(~is_val)
    nearest = sim[val][:, train].argmax(1)
    return loo, (y[train][nearest] == y[val]).double().mean().item()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", required=True, help="an Imagenette tree: <root>/{train,val}/<class>/*")
    parser.add_argument("--backbones", nargs="+", default=["dinov2_vits14_imgfocus", "efficientnet_lite0"])
    parser.add_argument("--inits", nargs="+", choices=["pretrained", "random"], default=["pretrained"],
                        help="each backbone's initializations, in this order (random: seed 0)")
    parser.add_argument("--weights-dir", default="weights")
    args = parser.parse_args(argv)

    def command() -> int:
        images, labels, is_val = load_tree(args.root)
        n_classes = len(set(labels.tolist()))
        same = np.array([(labels == c).sum() for c in labels]) - 1
        print(f"{len(images)} photos ({int(is_val.sum())} val), {n_classes} classes; chance: loo "
              f"{(same / (len(labels) - 1)).mean():.3f}, val {1 / n_classes:.3f}")
        pixels = torch.stack([torch.from_numpy(resize(centre_square(im, 224), 32)).float().flatten()
                              for im in images])
        rows = [("pixels", "32 x 32 RGB", *knn_scores(pixels - pixels.mean(0), labels, is_val))]
        settings = [(n, init == "pretrained") for init in args.inits for n in args.backbones]
        for name, pretrained in settings:
            torch.manual_seed(0)
            t = time.perf_counter()
            backbone = create_backbone(name, pretrained=pretrained, weights_dir=args.weights_dir).eval()
            feats = embed(backbone, images)
            label = f"{name} ({'pretrained' if pretrained else 'random'})"
            rows += [(label, k, *knn_scores(v, labels, is_val)) for k, v in feats.items()]
            print(f"{label}: {time.perf_counter() - t:.1f} s", file=sys.stderr)
        print("| backbone | feature | 1-NN loo | 1-NN val |\n|---|---|---|---|")
        for label, feature, loo, val in rows:
            print(f"| {label} | {feature} | {loo:.3f} | {val:.3f} |")
        return 0

    with torch.no_grad():  # not torch.set_grad_enabled(False): main() also runs inside other processes' tests
        return run_command(command)


if __name__ == "__main__":
    sys.exit(main())

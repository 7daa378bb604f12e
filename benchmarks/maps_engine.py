"""What computing a fixed backbone's maps costs with each ``model.maps_engine``: the module in PyTorch (``torch``,
channels-last for a CNN, as training runs it) against the same module exported to ONNX and run by ONNX Runtime's
CPU kernels (``onnxruntime``), on the pretrained backbones that run offline.

    python benchmarks/maps_engine.py                       # efficientnet_lite0 and dinov2_vits14_imgfocus
    python benchmarks/maps_engine.py --backbones efficientnet_lite0 --pairs 16 --repeats 5

Each engine encodes the same ``--pairs`` pairs (2 x pairs random images at the backbone's input size; the
content does not change the cost) ``--repeats`` times after one warm-up call, the best time kept; the maps of
the two engines are compared (largest absolute difference, against the largest map value). Every ratio is
measured within this one run, so machine load affects the engines alike.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402

from geo_transfer.run.maps_cache import OnnxRuntimeBackbone, encode  # noqa: E402
from geo_transfer.run.training import build_module  # noqa: E402


def best_seconds(engine, x: torch.Tensor, repeats: int) -> tuple[float, torch.Tensor]:
    """The best of ``repeats`` timed calls (after one warm-up) of :func:`encode` with ``engine``, and its maps."""
    out = encode(engine, x, torch.device("cpu"))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = encode(engine, x, torch.device("cpu"))
        times.append(time.perf_counter() - t)
    return min(times), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backbones", nargs="+", default=["efficientnet_lite0", "dinov2_vits14_imgfocus"])
    ap.add_argument("--pairs", type=int, default=16, help="pairs per call (the maps stage's batch: 16)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"{os.cpu_count()} CPUs, {torch.get_num_threads()} threads, load average {os.getloadavg()[0]:.1f}",
          flush=True)
    print("| backbone | map | torch (s / pair) | onnxruntime (s / pair) | torch / onnxruntime | max abs. diff. |")
    print("|---|---|---|---|---|---|")
    for name in args.backbones:
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose(config_name="train", overrides=[f"backbone={name}", "backbone.pretrained=true"])
        backbone = build_module(cfg).backbone.eval()
        side = int(cfg.backbone.img_size)
        x = torch.randn(2 * args.pairs, 3, side, side, generator=torch.Generator().manual_seed(0))
        engine = OnnxRuntimeBackbone(backbone, side)
        with torch.no_grad():
            t_torch, m_torch = best_seconds(backbone, x, args.repeats)
            t_ort, m_ort = best_seconds(engine, x, args.repeats)
        diff = float((m_torch - m_ort).abs().max())
        print(f"| {name} | {tuple(m_torch.shape[2:])} | {t_torch / args.pairs:.4f} | {t_ort / args.pairs:.4f} | "
              f"{t_torch / t_ort:.2f} | {diff:.1e} (of {float(m_torch.abs().max()):.1f}) |", flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

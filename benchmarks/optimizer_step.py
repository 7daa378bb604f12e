"""What one optimizer step costs on this machine: PyTorch's single-tensor Adam loop (its CPU default), the foreach
loop, and the fused kernel (``optim.fused=true``; ``null`` takes it on a GPU only), over the trainable parameters of
real configurations.

    python benchmarks/optimizer_step.py                  # experiment=demo and both arms of experiment=vit_vs_cnn_mini
    python benchmarks/optimizer_step.py --steps 10 -- experiment=f_sanity

Each configuration's module is built as train.py builds it (random init: the weights do not change the cost),
its trainable parameters get gradients in their own layout (as autograd gives them), and each variant takes
``--steps`` Adam steps after one warm-up step. Every ratio is measured within this one run, so machine load
affects the variants alike.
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

from geo_transfer.run.training import build_module  # noqa: E402

CONFIGS = {
    "demo (Lite0, its last stages and the head)": ["experiment=demo"],
    "mini F, Lite0": ["experiment=vit_vs_cnn_mini", "mini_task=fmatrix"],
    "mini F, ViT-S/14": ["experiment=vit_vs_cnn_mini", "mini_task=fmatrix", "backbone=dinov2_vits14_imgfocus"],
    "mini rigid, ViT-S/14": ["experiment=vit_vs_cnn_mini", "mini_task=rigid", "backbone=dinov2_vits14_imgfocus"],
}
VARIANTS = {"single-tensor (CPU default)": {"fused": False}, "foreach": {"foreach": True}, "fused": {"fused": True}}


def step_seconds(params: list[torch.nn.Parameter], steps: int, **kw) -> float:
    opt = torch.optim.Adam(params, lr=1e-4, **kw)
    opt.step()
    t = time.perf_counter()
    for _ in range(steps):
        opt.step()
    return (time.perf_counter() - t) / steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("overrides", nargs="*", help="one configuration's overrides instead of the built-in ones")
    args = ap.parse_args(argv)
    configs = {" ".join(args.overrides): args.overrides} if args.overrides else CONFIGS
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; Adam step, s (ratio to the default loop)")
    for name, overrides in configs.items():
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose(config_name="train", overrides=overrides)
        params = [p for p in build_module(cfg, pretrained=False).parameters() if p.requires_grad]
        for p in params:
            p.grad = torch.empty_like(p).normal_()
        times = {v: step_seconds(params, args.steps, **kw) for v, kw in VARIANTS.items()}
        base = times["single-tensor (CPU default)"]
        cells = ", ".join(f"{v} {t:.3f} ({t / base:.2f})" for v, t in times.items())
        print(f"{name}: {sum(p.numel() for p in params) / 1e6:.1f} M trainable; {cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Evaluate a checkpoint or a baseline: ``python evaluate.py ckpt_path=<ckpt> [data=...]``,
``python evaluate.py baseline=constant task=fmatrix data=kitti``.

The model is rebuilt from the config stored in the checkpoint; see :func:`geo_transfer.run.training.evaluate`.
"""

import os
from pathlib import Path

os.environ.setdefault("GEO_TRANSFER_ROOT", str(Path(__file__).resolve().parent))

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from geo_transfer.run.cli import hydra_command, run_main  # noqa: E402
from geo_transfer.run.training import evaluate  # noqa: E402


@hydra.main(version_base="1.3", config_path="conf", config_name="eval")
def main(cfg: DictConfig) -> float | None:
    return run_main(evaluate, cfg)


if __name__ == "__main__":
    hydra_command(main)

"""Train a model: ``python train.py backbone=dino_vitb16 task=fmatrix data.n=32``.

Sweeps: ``python train.py -m experiment=kitti_grid`` (see README). The work is in
:func:`geo_transfer.run.training.train`; this file only wires it to Hydra.
"""

import os
from pathlib import Path

os.environ.setdefault("GEO_TRANSFER_ROOT", str(Path(__file__).resolve().parent))

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from geo_transfer.run.cli import hydra_command, run_main  # noqa: E402
from geo_transfer.run.training import train  # noqa: E402


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    return run_main(train, cfg)


if __name__ == "__main__":
    hydra_command(main)

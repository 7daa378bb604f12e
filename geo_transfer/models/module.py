"""The one LightningModule: Siamese backbone + pair encoder + task head.

It is built from plain config dictionaries (``backbone``, ``encoder``, ``task``, ``optim``, ``scheduler``), which
are saved as hyper-parameters, so a checkpoint rebuilds the same network without pickled modules.
"""

from __future__ import annotations

import inspect
import logging
from typing import Any

import lightning as L
import torch
from torch import Tensor
from torchmetrics import MeanMetric

from geo_transfer.models.backbones import backbone_from_config
from geo_transfer.models.encoder import PairEncoder
from geo_transfer.models.freezing import check_finetune, check_lora_backbone, fixed_parts
from geo_transfer.models.lora import LORA_ARGS, add_lora
from geo_transfer.models.tasks import make_task

log = logging.getLogger(__name__)


class GeoTransferModule(L.LightningModule):
    """Regress a rigid transform or a fundamental matrix from an image pair.

    Args:
        backbone: backbone config (``name`` plus :func:`create_backbone` arguments; other keys ignored).
        encoder: :class:`PairEncoder` arguments (``inputs``, ``features``, ``conv_channels``, ``pool_kernel``).
        task: task config (``name`` plus the task's settings).
        optim: the optimizer: a ``torch.optim`` class (``_target_``, default Adam) and its arguments, ``lr``
            (paper: 1e-4), ``weight_decay``, ..., plus ``backbone_lr`` (``None`` = ``lr``) and ``fused``
            (:meth:`configure_optimizers`).
        finetune: what trains: ``full`` (all that the backbone config leaves unfrozen), ``head_conv``
            (the encoder's convolutions and the head), ``head`` (the head only), ``lora`` (low-rank adapters in
            the frozen backbone, the encoder's convolutions and the head); the rule is
            :mod:`geo_transfer.models.freezing`.
        scheduler: a ``torch.optim.lr_scheduler`` class (``_target_``) and its arguments, or ``None``: a
            constant learning rate (:meth:`configure_optimizers`).
        lora: with ``finetune=lora``, :func:`geo_transfer.models.lora.add_lora` arguments (``rank``, ``alpha``,
            ``dropout``, ``target_modules``); ignored otherwise.
        panel_pairs: val pairs drawn in the TensorBoard image panel by :class:`geo_transfer.run.tensorboard.ValPanels`
            (0 disables it).
        compile: ``torch.compile`` the backbone in place (parameter names, so checkpoints, unchanged).
            (CNN backbones already run channels-last: see :class:`PairEncoder`.)
    """

    def __init__(
        self,
        backbone: dict,
        encoder: dict,
        task: dict,
        optim: dict,
        finetune: str = "full",
        panel_pairs: int = 4,
        compile: bool = False,
        lora: dict | None = None,
        scheduler: dict | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        check_finetune(finetune)
        self.task = make_task(dict(task))
        if finetune == "lora":
            check_lora_backbone(backbone)
        net = backbone_from_config(backbone)
        #: what metrics.json records of the adapters (:func:`add_lora`); None unless finetune=lora
        self.lora_record = None
        if finetune == "lora":  # adapters before the encoder is built: a CNN's go channels-last with it
            self.lora_record = add_lora(net, **{k: v for k, v in (lora or {}).items() if k in LORA_ARGS})
        self.encoder = PairEncoder(net, **encoder)
        self.head = self.task.make_head(self.encoder.out_dim, image_size=net.img_size)
        self.val_metrics = self.task.make_metrics()
        self.test_metrics = self.task.make_metrics()
        # A metric object, not a plain value: Lightning's averaging of plain values over ranks weights
        # them by integer-divided batch counts, which is wrong for uneven test shards. NaN is kept (not dropped
        # from the mean, torchmetrics' default), so a diverged loss shows (geo_transfer.run.finite).
        self.val_loss, self.test_loss = MeanMetric(nan_strategy="disable"), MeanMetric(nan_strategy="disable")
        self.optim_cfg = dict(optim)
        self.scheduler_cfg = dict(scheduler) if scheduler is not None else None
        self.panel_pairs = panel_pairs
        for part in fixed_parts(net, self.encoder.conv, finetune):
            part.requires_grad_(False)
        self.finetune = finetune
        self.compile_backbone = bool(compile)
        self.train()  # Lightning keeps each submodule's mode as it finds it: put the fixed parts in eval now

    @property
    def backbone(self):
        return self.encoder.backbone

    def train(self, mode: bool = True):
        super().train(mode)
        # Parts fine-tuning leaves fixed keep their BatchNorm statistics.
        if mode:
            for part in fixed_parts(self.backbone, self.encoder.conv, self.finetune):
                part.eval()
        return self

    def on_fit_start(self) -> None:
        self.prepare_for_device()

    def prepare_for_device(self, **compile_options) -> None:
        """Compile the backbone if ``compile`` is set (idempotent); ``compile_options`` go to ``torch.compile``
        (``model.compile`` passes none: the inductor backend)."""
        if self.compile_backbone and not getattr(self.backbone, "_compiled_call_impl", None):
            self.backbone.compile(**compile_options)

    def forward(self, img1: Tensor, img2: Tensor) -> Tensor:
        return self.head(self.encoder(img1, img2))

    def features(self, batch: dict) -> Tensor:
        """The vector the head reads, from a batch of images or of a fixed backbone's maps ``map1``, ``map2``
        (``model.cache_maps``, :mod:`geo_transfer.run.maps_cache`): the same function either way."""
        if "map1" in batch:
            a, b = batch["map1"], batch["map2"]
            if self.backbone.family == "cnn":  # the layout the backbone gives them in (Encoder.forward)
                a, b = (m.contiguous(memory_format=torch.channels_last) for m in (a, b))
            return self.encoder.features_of_maps(a, b)
        return self.encoder(batch["img1"], batch["img2"])

    def predict_and_loss(self, batch: dict) -> tuple[Tensor, dict[str, Tensor]]:
        """The prediction for ``batch`` and the task's loss terms (with the head's pose where the loss reads it)."""
        x = self.features(batch)
        pred, pose = self.head.with_pose(x) if self.task.uses_pose else (self.head(x), None)
        return pred, self.task.loss(pred, batch, pose=pose)

    def param_counts(self) -> dict[str, int]:
        """``backbone`` (the paper's count of the pretrained tower), ``trainable`` and ``total`` of this model."""
        return {
            "backbone": int(self.backbone.param_counts()["backbone"]),
            "trainable": sum(p.numel() for p in self.parameters() if p.requires_grad),
            "total": sum(p.numel() for p in self.parameters()),
        }

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        pred, losses = self.predict_and_loss(batch)
        bs = len(pred)
        for k, v in losses.items():
            self.log(f"train/{k}", v, batch_size=bs, prog_bar=k == "loss", on_step=True, on_epoch=False)
        return losses["loss"]

    def _eval_step(self, batch: dict, stage: str, metrics) -> Tensor:
        pred, losses = self.predict_and_loss(batch)
        loss = losses["loss"]
        self.task.update_metrics(metrics, pred, batch)
        mean_loss = self.val_loss if stage == "val" else self.test_loss
        mean_loss.update(loss.detach(), weight=len(pred))
        self.log(f"{stage}/loss", mean_loss)
        for name, m in metrics.items():
            self.log(f"{stage}/{name}", m, prog_bar=stage == "val" and name == self.task.metric_names[0])
        return pred

    def validation_step(self, batch: dict, batch_idx: int) -> Tensor:
        # The prediction goes to the callbacks: geo_transfer.run.tensorboard.ValPanels draws the first batch.
        return self._eval_step(batch, "val", self.val_metrics)

    def on_validation_epoch_end(self) -> None:
        if self.trainer.sanity_checking or self.global_rank != 0:
            return
        logged = self.trainer.callback_metrics
        shown = ", ".join(f"{k} {float(logged[k]):.4g}" for k in sorted(logged) if k.startswith("val/"))
        log.info("step %d: %s", self.global_step, shown)

    def test_step(self, batch: dict, batch_idx: int) -> Tensor:
        return self._eval_step(batch, "test", self.test_metrics)  # the prediction: checked for NaN by a callback

    def configure_optimizers(self) -> Any:
        """The optimizer of ``optim`` over two parameter groups, and the scheduler of ``scheduler``.

        ``optim`` names a ``torch.optim`` class (``_target_``, built with ``_partial_`` once the parameters
        exist; the paper's Adam when absent) and its arguments; two keys are the module's own and are not passed to
        the class: ``backbone_lr``, the learning rate of the backbone's group (``None``: ``lr``), and ``fused``
        (``None``: the fused CUDA kernel when the parameters are on a GPU, the same update up to rounding; else
        the class's default; ``True`` takes the fused kernel on the CPU too, where PyTorch has one: Adam, AdamW,
        SGD, Adagrad, several times faster than the CPU's single-tensor loop for a large head, and a different
        rounding, which a short run amplifies: docs/performance.md). The groups, in this order: the trainable parameters outside the backbone (encoder
        convolutions and head) at ``lr``, then the backbone's trainable ones. ``lr`` defaults to the paper's 1e-4.

        ``scheduler`` (``None``: a constant learning rate) names a ``torch.optim.lr_scheduler`` class the same
        way, stepped every optimizer step; its ``T_max``, when the class takes one and the config does not give
        it, is the run's optimizer steps (``scheduler=cosine``: decay to 0 over the run).
        """
        from hydra.utils import instantiate

        args = dict(self.optim_cfg)
        args.setdefault("_target_", "torch.optim.Adam")
        args["_partial_"] = True
        lr = args["lr"] = float(args.get("lr", 1e-4))
        backbone_lr = args.pop("backbone_lr", None)
        fused = args.pop("fused", None)
        if fused is None:
            fused = self.device.type == "cuda"
        if fused:
            args["fused"] = True
        bb = [p for p in self.backbone.parameters() if p.requires_grad]
        rest = [p for n, p in self.named_parameters() if p.requires_grad and not n.startswith("encoder.backbone.")]
        groups = [{"params": rest, "lr": lr}]
        if bb:
            groups.append({"params": bb, "lr": float(backbone_lr) if backbone_lr is not None else lr})
        opt = instantiate(args)(groups)
        if self.scheduler_cfg is None:
            return opt
        make = instantiate({**self.scheduler_cfg, "_partial_": True})
        steps = {}
        if "T_max" in inspect.signature(make.func).parameters and "T_max" not in make.keywords:
            steps["T_max"] = max(1, int(self.trainer.estimated_stepping_batches))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": make(opt, **steps), "interval": "step"}}

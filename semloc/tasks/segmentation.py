"""SegmentationModule: DeepLabV3+ trained on labelled street images (thesis Section 3.2).

The thesis trains DeepLabV3+ (ImageNet ResNet-18 encoder) on CamVid's 11 classes
("Pretrained DeepLabv3+"), then retrains it on weakly-labelled target-domain images
("Retrained-1") plus horizon-adjusted source images ("Retrained-2"). This module
trains on the datamodule's ``labelled_images`` batches with pixel-wise cross-entropy
(void ignored), and scores every ``labelled`` validation/test loader with per-class
IoU, their mean (``val/miou``) and pixel accuracy, logged per epoch with a few
``input | prediction | ground truth`` panels in TensorBoard. With several processes
(DDP) they are of the whole split all the same: each image is scored on one rank (the
datamodule's evaluation shares), and torchmetrics sums the ranks' confusion matrices.

Because the point of the segmentation is localization, :meth:`embed` turns the
softmax probabilities into the hand-crafted class-ratio pyramid (Eq. 3.1, grids 1
and 2): where the validation split has database and query images,
:class:`~semloc.callbacks.RetrievalValidation` reports the downstream
``val/recall@5`` of each checkpoint alongside its mIoU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, Literal, Self, cast

import torch
import torch.nn.functional as F
from lightning.pytorch.loggers import TensorBoardLogger
from lightning.pytorch.utilities.types import OptimizerLRSchedulerConfig
from torch import Tensor, nn
from torchmetrics import MetricCollection
from torchmetrics.classification import MulticlassAccuracy, MulticlassJaccardIndex

from semloc.data.datamodule import LABELLED
from semloc.data.palette import CAMVID_CLASSES, N_CLASSES, VOID
from semloc.descriptors.handcrafted import class_ratio_pyramid_soft
from semloc.errors import (
    BOOLEAN,
    Check,
    SemlocInputError,
    check_fields,
    either,
    integer,
    list_of,
    one_of,
    optional,
    require_file,
)
from semloc.models.checkpoint import read_checkpoint
from semloc.models.segmentation import OUTPUT_STRIDES, AtrousRates, build_deeplabv3plus
from semloc.reporting.tensorboard import segmentation_panel
from semloc.tasks.retrieval_task import OPTIMISER_RANGES, RetrievalTask

Optimizer = Literal["adamw", "sgd"]
Schedule = Literal["poly", "cosine"]
EVAL_SPLITS = ("val", "test")
SEGMENTATION_RANGES: dict[str, Check] = {
    **OPTIMISER_RANGES,
    "num_classes": integer(2, 256),  # label maps are uint8
    "descriptor_grids": list_of(integer(1)),
    "log_images": integer(0),
    "encoder_depth": one_of(3, 4, 5),
    "decoder_channels": integer(1),
    "output_stride": one_of(*OUTPUT_STRIDES),
    "atrous_rates": optional(either(one_of("auto"), list_of(integer(1), 3))),
    "channels_last": BOOLEAN,
}
"""Checked when the module is built: one line naming the field, not a tensor error."""


def _metrics(num_classes: int) -> MetricCollection:
    """Per-class IoU (NaN for a class absent from predictions and labels) and pixel accuracy."""
    return MetricCollection(
        {
            "iou": MulticlassJaccardIndex(
                num_classes, average="none", ignore_index=VOID, zero_division=math.nan
            ),
            "pixel_acc": MulticlassAccuracy(num_classes, average="micro", ignore_index=VOID),
        }
    )


def _load_network_weights(net: nn.Module, checkpoint: Path) -> None:
    """Copy the network weights (``net.*``) of a SegmentationModule checkpoint into ``net``.

    Every tensor must be there with its shape and none be left over, so that a teacher
    of another size (encoder, classes, depth, decoder channels) is refused by name
    instead of half-loaded.
    """
    require_file(checkpoint, "init_checkpoint")
    state = read_checkpoint(checkpoint)["state_dict"]
    weights = {k.removeprefix("net."): v for k, v in state.items() if k.startswith("net.")}
    expected = net.state_dict()
    missing = [k for k in expected if k not in weights]
    unexpected = [k for k in weights if k not in expected]
    wrong = [k for k in expected if k in weights and weights[k].shape != expected[k].shape]
    if missing or unexpected or wrong:
        example = (
            f"{wrong[0]}: {tuple(weights[wrong[0]].shape)} in the file, "
            f"{tuple(expected[wrong[0]].shape)} here"
            if wrong
            else (missing or unexpected)[0]
        )
        raise SemlocInputError(
            f"{checkpoint}: init_checkpoint does not fit this network ({len(missing)} tensors "
            f"missing, {len(unexpected)} unexpected, {len(wrong)} of another shape, e.g. "
            f"{example}); build it like the checkpoint's (encoder, num_classes, "
            "encoder_depth, decoder_channels)"
        )
    net.load_state_dict(weights)


class SegmentationModule(RetrievalTask):
    """DeepLabV3+ for 11-class segmentation, selected by mIoU and downstream recall.

    Args:
        encoder: ``resnet18`` (thesis) or ``mobilenet_v2`` (ImageNet weights offline).
        encoder_weights: ``imagenet``, an encoder state-dict file, or None (random).
        num_classes: output classes (the CamVid 11; id 11 is void and ignored).
        lr, weight_decay: optimiser settings.
        optimizer: ``adamw`` or ``sgd`` (momentum ``momentum``, Nesterov off).
        lr_schedule: ``poly`` (DeepLab's (1 - t/T)^0.9) or ``cosine``, stepped per
            batch over the trainer's ``max_epochs`` (or ``max_steps``).
        class_weights: cross-entropy weight per class (e.g. median-frequency
            balancing), None for uniform.
        descriptor_grids: the class-ratio pyramid of :meth:`embed` (Eq. 3.1).
        log_images: images per validation epoch shown in TensorBoard (0: none).
        encoder_depth, decoder_channels: network size (5 and 256: smp's DeepLabV3+;
            4 and 64: the small demo segmenter of ``zoo/``).
        init_checkpoint: a SegmentationModule checkpoint whose network weights this
            network starts from (``encoder_weights`` is then not loaded), built like this
            one: in self-training (:mod:`semloc.weak.self_training`, CBST) the student
            starts from its teacher, not from ImageNet as the thesis's retrained models
            (Section 3.2) did.
        output_stride: 16 (smp's) or 8 (a feature map twice as fine, 2-3x the step time).
        atrous_rates: the ASPP rates: three integers, ``auto`` (they follow the input
            size, :func:`~semloc.models.segmentation.atrous_rates_for`), or None for smp's
            12/24/36, which at 120x160 sample only padding.
        channels_last: run the network in channels-last memory format, faster on CPU for
            both encoders (``benchmarks/results/segmentation.json``, ``step_configs``;
            bf16 is the trainer's ``precision: bf16-mixed``, faster for ResNet-18 only, on a
            CPU with native bf16: refused on one without).
    """

    class_weights: Tensor | None  # a (non-persistent) buffer

    def __init__(
        self,
        encoder: str = "resnet18",
        encoder_weights: str | None = "imagenet",
        num_classes: int = N_CLASSES,
        lr: float = 1e-3,
        weight_decay: float = 1e-4,
        optimizer: Optimizer = "adamw",
        momentum: float = 0.9,
        lr_schedule: Schedule = "poly",
        class_weights: Sequence[float] | None = None,
        descriptor_grids: Sequence[int] = (1, 2),
        log_images: int = 4,
        encoder_depth: int = 5,
        decoder_channels: int = 256,
        init_checkpoint: str | None = None,
        output_stride: int = 16,
        atrous_rates: AtrousRates | None = None,
        channels_last: bool = False,
    ) -> None:
        super().__init__()
        check_fields(locals(), SEGMENTATION_RANGES, prefix="model.init_args.")
        if optimizer not in ("adamw", "sgd"):
            raise SemlocInputError(f"optimizer must be adamw or sgd, got {optimizer!r}")
        if lr_schedule not in ("poly", "cosine"):
            raise SemlocInputError(f"lr_schedule must be poly or cosine, got {lr_schedule!r}")
        if class_weights is not None and len(class_weights) != num_classes:
            raise SemlocInputError(
                f"class_weights has {len(class_weights)} values for {num_classes} classes"
            )
        self.save_hyperparameters()
        initial = None if init_checkpoint is not None else encoder_weights
        self.net = build_deeplabv3plus(
            encoder,
            initial,
            num_classes,
            encoder_depth,
            decoder_channels,
            output_stride,
            atrous_rates,
        )
        if init_checkpoint is not None:
            _load_network_weights(self.net, Path(init_checkpoint))
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.net.to(memory_format=self.memory_format)
        weights = torch.tensor(class_weights, dtype=torch.float32) if class_weights else None
        self.register_buffer("class_weights", weights, persistent=False)
        self.metrics = nn.ModuleDict({s: _metrics(num_classes) for s in EVAL_SPLITS})
        self.class_names = (
            CAMVID_CLASSES if num_classes == N_CLASSES else tuple(map(str, range(num_classes)))
        )

    @classmethod
    def load_from_checkpoint(
        cls, checkpoint_path: str | Path | IO, *args: Any, **kwargs: Any
    ) -> Self:
        """Lightning's loader, without first initialising the network from ImageNet or
        from its ``init_checkpoint``.

        The checkpoint holds every weight, so the ImageNet file (for ResNet-18, a Hugging
        Face Hub download) is not needed, and offline may not be available; nor is the
        teacher checkpoint a student started from, which may be gone.
        """
        kwargs.setdefault("encoder_weights", None)
        kwargs.setdefault("init_checkpoint", None)
        return super().load_from_checkpoint(checkpoint_path, *args, **kwargs)

    # ----------------------------------------------------------------- model
    def forward(self, images: Tensor) -> Tensor:
        """[0, 1] RGB ``(B, 3, H, W)`` -> class logits ``(B, C, H, W)``."""
        return self.net(images.contiguous(memory_format=self.memory_format))

    @torch.no_grad()
    def predict_probs(self, images: Tensor) -> Tensor:
        """Softmax class probabilities ``(B, C, H, W)`` of [0, 1] RGB ``(B, 3, H, W)``.

        Runs in eval mode without gradients (the previous mode is restored), on the
        module's device; any H and W.
        """
        was_training = self.training
        self.eval()
        try:
            return self(images.to(self.device, torch.float32)).softmax(dim=1)
        finally:
            self.train(was_training)

    def embed(self, batch: dict) -> Tensor:
        """Class-ratio pyramid (Eq. 3.1) of the softmax probabilities: ``(B, grids² x C)``."""
        probs = self(batch["image"]).softmax(dim=1)
        return class_ratio_pyramid_soft(probs, grids=tuple(self.hparams.descriptor_grids))

    def loss(self, logits: Tensor, labels: Tensor) -> Tensor:
        """Pixel-wise cross-entropy; void pixels are ignored."""
        return F.cross_entropy(logits, labels, weight=self.class_weights, ignore_index=VOID)

    # -------------------------------------------------------------- training
    def training_step(self, batch: dict, batch_idx: int) -> Tensor | None:
        labels = batch["label"]
        if not (labels != VOID).any():
            return None  # an all-void batch has no loss to follow
        loss = self.loss(self(batch["image"]), labels)
        self.log("train/loss", loss, prog_bar=True, batch_size=len(labels))
        return loss

    def configure_optimizers(self) -> OptimizerLRSchedulerConfig:
        hp = self.hparams
        params = [p for p in self.parameters() if p.requires_grad]
        opt: torch.optim.Optimizer
        sched: torch.optim.lr_scheduler.LRScheduler
        if hp.optimizer == "adamw":
            opt = torch.optim.AdamW(params, lr=hp.lr, weight_decay=hp.weight_decay)
        else:
            opt = torch.optim.SGD(
                params, lr=hp.lr, momentum=hp.momentum, weight_decay=hp.weight_decay
            )
        total = max(1, int(self.trainer.estimated_stepping_batches))
        if hp.lr_schedule == "poly":
            sched = torch.optim.lr_scheduler.LambdaLR(
                opt, lambda step: max(0.0, 1.0 - step / total) ** 0.9
            )
        else:
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # ------------------------------------------------------------ evaluation
    def evaluate_batch(self, batch: dict, batch_idx: int, role: str, split: str) -> None:
        """Accumulate IoU / pixel accuracy of a ``labelled`` batch; log its loss and, for
        the first validation batch, the TensorBoard panel."""
        if role != LABELLED:
            return
        logits = self(batch["image"])
        labels = batch["label"]
        predictions = logits.argmax(dim=1)
        cast(MetricCollection, self.metrics[split]).update(predictions, labels)
        if (labels != VOID).any():
            loss = self.loss(logits, labels)
            # one labelled loader per split: no "/dataloader_idx_N" suffix on the name; with
            # several processes, the mean over every rank's images (synced at epoch end)
            self.log(
                f"{split}/loss",
                loss,
                batch_size=len(labels),
                add_dataloader_idx=False,
                sync_dist=True,
            )
        if batch_idx == 0 and self.hparams.log_images > 0:
            self._log_panel(batch["image"], predictions, labels, split)

    def _log_panel(self, images: Tensor, predictions: Tensor, labels: Tensor, split: str) -> None:
        logger = next((lg for lg in self.loggers if isinstance(lg, TensorBoardLogger)), None)
        if logger is None or self.trainer.sanity_checking:
            return
        n = self.hparams.log_images
        panel = segmentation_panel(images[:n], predictions[:n], labels[:n])
        logger.experiment.add_image(
            f"{split}/segmentation", panel, global_step=self.global_step, dataformats="HWC"
        )

    def _log_metrics(self, split: str) -> None:
        metrics = cast(MetricCollection, self.metrics[split])
        if not metrics["iou"].update_called:
            return
        scores = metrics.compute()
        metrics.reset()
        iou = scores["iou"]
        values = {f"{split}/miou": iou.nanmean(), f"{split}/pixel_acc": scores["pixel_acc"]}
        values.update(
            {
                f"{split}/iou/{name}": v
                for name, v in zip(self.class_names, iou, strict=True)
                if not v.isnan()
            }
        )
        # torchmetrics' compute() summed the ranks' confusion matrices: the same values on
        # every rank, which sync_dist averages (so that Lightning sees them as synced)
        self.log_dict(values, sync_dist=True)

    def on_validation_epoch_end(self) -> None:
        self._log_metrics("val")

    def on_test_epoch_end(self) -> None:
        self._log_metrics("test")

"""Classical F estimation: feature matches + Lowe's ratio test + a robust estimator (OpenCV), on the network's inputs.

``sift_ransac`` estimates on exactly the 224x224 pairs the model sees (the images are de-normalized
back to uint8); ``sift_ransac_full`` estimates on the full-resolution source images and maps the
estimate through the item's resize and crop (``F' = A2^-T F A1^-1``). Both are scored on the same
points with the same metrics. The same two ways exist for the other detector/estimator pairs of
:data:`ESTIMATORS`: ``sift_magsac`` (SIFT + MAGSAC++, ``cv2.USAC_MAGSAC``) and ``orb_ransac`` (ORB + RANSAC),
each with a ``_full`` twin. A pair where the estimator
finds no F (fewer than 8 matches, or no consensus) gets NaN, which the metrics skip and count; the
number of such pairs is reported beside the metrics as ``failed_pairs``.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from geo_transfer.data.pairs.images import read_gray, to_uint8
from geo_transfer.errors import ConfigError
from geo_transfer.geometry.fundamental import normalize_fundamental, transform_fundamental
from geo_transfer.geometry.image_transforms import crop_matrix, resize_matrix
from geo_transfer.matching.features import orb_matches, sift_matches

#: Feature matchers by detector name: ``(img1, img2, ratio) -> (pts1, pts2)`` in pixels of the images.
MATCHERS = {"sift": sift_matches, "orb": orb_matches}
#: Robust F estimators of ``cv2.findFundamentalMat`` by name.
METHODS = {"ransac": cv2.FM_RANSAC, "magsac": cv2.USAC_MAGSAC}


def estimate_fundamental(
    img1: np.ndarray, img2: np.ndarray, ratio: float = 0.8, threshold_px: float = 1.0, confidence: float = 0.999,
    detector: str = "sift", method: str = "ransac", max_iters: int = 1000,
) -> np.ndarray | None:
    """``(3, 3)`` F with ``x2^T F x1 = 0`` from two uint8 images, or ``None`` when the estimator fails.

    Args:
        img1, img2: ``(H, W)`` or ``(H, W, 3)`` uint8 images.
        ratio: Lowe's ratio-test threshold.
        threshold_px: inlier threshold, pixels (distance to the epipolar line; MAGSAC++: the largest noise sigma).
        confidence: RANSAC confidence.
        detector: key of :data:`MATCHERS` (``sift`` | ``orb``).
        method: key of :data:`METHODS` (``ransac`` | ``magsac``).
        max_iters: iteration cap of the estimator (OpenCV's default, 1000, for every method).
    """
    if detector not in MATCHERS or method not in METHODS:
        raise ConfigError(f"detector={detector!r}, method={method!r}: expected one of {sorted(MATCHERS)} and "
                         f"one of {sorted(METHODS)}")
    pts1, pts2 = MATCHERS[detector](img1, img2, ratio=ratio)
    if len(pts1) < 8:
        return None
    F, _ = cv2.findFundamentalMat(pts1, pts2, METHODS[method], threshold_px, confidence, max_iters)
    if F is None or F.shape != (3, 3):  # OpenCV may return several stacked solutions or none
        return None
    return F


class SiftRansacPredictor:
    """Baseline predictor over batches: one matching + robust-estimator F per pair (SIFT + RANSAC unless
    ``detector``/``method`` say otherwise, see :func:`estimate_fundamental`), normalized like the GT."""

    def __init__(self, mean, std, ratio: float = 0.8, threshold_px: float = 1.0, detector: str = "sift",
                 method: str = "ransac") -> None:
        self.mean, self.std, self.ratio, self.threshold_px = mean, std, ratio, threshold_px
        self.detector, self.method = detector, method
        self.failed = 0

    def estimate(self, img1: np.ndarray, img2: np.ndarray) -> np.ndarray | None:
        return estimate_fundamental(img1, img2, self.ratio, self.threshold_px, detector=self.detector,
                                    method=self.method)

    def __call__(self, batch: dict) -> Tensor:
        out = torch.full((len(batch["img1"]), 3, 3), float("nan"), dtype=torch.float64)
        cv2.setRNGSeed(0)  # RANSAC samples with OpenCV's generator: the same pairs give the same estimate
        for i in range(len(out)):
            a = to_uint8(batch["img1"][i].float(), self.mean, self.std)
            b = to_uint8(batch["img2"][i].float(), self.mean, self.std)
            F = self.estimate(a, b)
            if F is None:
                self.failed += 1
            else:
                out[i] = normalize_fundamental(torch.from_numpy(F))
        return out.to(batch["F"].dtype)


class FullResolutionSiftRansacPredictor(SiftRansacPredictor):
    """The same estimate on the source files of each pair (``meta["file1"]``, ``meta["file2"]``), mapped to the crop."""

    def __init__(self, image_size: int, **kwargs) -> None:
        super().__init__(mean=None, std=None, **kwargs)
        self.image_size = image_size

    def __call__(self, batch: dict) -> Tensor:
        out = torch.full((len(batch["img1"]), 3, 3), float("nan"), dtype=torch.float64)
        cv2.setRNGSeed(0)
        for i, meta in enumerate(batch["meta"]):
            if "file1" not in meta:
                raise ConfigError("the full-resolution baselines (*_full) need pairs read from image files (data=kitti "
                                 "or data=flyingthings); use the crop version (without _full) for this data")
            a, b = read_gray(meta["file1"]), read_gray(meta["file2"])
            F = self.estimate(a, b)
            if F is None:
                self.failed += 1
                continue
            crop = crop_matrix(*meta["crop_xy"], dtype=torch.float64)
            S = (self.image_size, self.image_size)
            A1 = crop @ resize_matrix((a.shape[1], a.shape[0]), S, dtype=torch.float64)
            A2 = crop @ resize_matrix((b.shape[1], b.shape[0]), S, dtype=torch.float64)
            out[i] = normalize_fundamental(transform_fundamental(torch.from_numpy(F), A1, A2))
        return out.to(batch["F"].dtype)


def matching_predictors(detector: str, method: str):
    """``(crop, full-resolution)`` predictor factories ``(task, dm) -> predictor`` of one detector/estimator."""

    def crop(task, dm) -> SiftRansacPredictor:
        return SiftRansacPredictor(dm.mean, dm.std, detector=detector, method=method)

    def full(task, dm) -> FullResolutionSiftRansacPredictor:
        return FullResolutionSiftRansacPredictor(dm.image_size, detector=detector, method=method)

    return crop, full


#: Baseline names of the matching estimators: ``name`` on the crops, ``name_full`` at full resolution.
ESTIMATORS = {"sift_ransac": ("sift", "ransac"), "sift_magsac": ("sift", "magsac"), "orb_ransac": ("orb", "ransac")}
MATCHING_BASELINES = {}
for _name, (_detector, _method) in ESTIMATORS.items():
    MATCHING_BASELINES[_name], MATCHING_BASELINES[f"{_name}_full"] = matching_predictors(_detector, _method)

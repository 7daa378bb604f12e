"""Feature matching: SIFT and ORB keypoints, nearest-neighbour descriptor matches and the ratio test.

Pure functions of images held in memory (``numpy`` arrays, pixels of the image given); reading files is the
caller's (:func:`geo_transfer.data.pairs.images.read_gray`). The data modules match real pairs with these
(:mod:`geo_transfer.data.pairs.correspondences`) and the classical baselines estimate F from them
(:mod:`geo_transfer.baselines.sift_ransac`), so both see the same matcher.
"""

from __future__ import annotations

import cv2
import numpy as np

#: ``(pts1, pts2)``: two ``(N, 2)`` float32 arrays of matched pixels, row ``i`` of each one match.
Points = tuple[np.ndarray, np.ndarray]


def to_gray(img: np.ndarray) -> np.ndarray:
    """``(H, W)`` or ``(H, W, 3)`` RGB uint8 -> ``(H, W)`` uint8 gray."""
    if img.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got {img.dtype}")
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {img.shape}")

def sift_features(img: np.ndarray, n_features: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints and descriptors of one image.

    Args:
        img: ``(H, W)`` gray or ``(H, W, 3)`` RGB uint8, at the resolution the points are wanted in.
        n_features: keypoints kept (best first); 0 keeps all.

    Returns:
        xy: ``(K, 2)`` float32 keypoint positions in pixels of ``img`` ((0, 0) the centre of the top-left pixel,
            OpenCV's keypoint convention).
        desc: ``(K, 128)`` float32 descriptors.
    """
    keypoints, desc = cv2.SIFT_create(nfeatures=n_features).detectAndCompute(to_gray(img), None)
    xy = np.array([k.pt for k in keypoints], dtype=np.float32).reshape(-1, 2)
    return xy, (desc if desc is not None else np.zeros((0, 128), np.float32))


def match_features(
    feat1: tuple[np.ndarray, np.ndarray],
    feat2: tuple[np.ndarray, np.ndarray],
    ratio: float = 0.8,
    decay_every: int | None = None,
    norm: int = cv2.NORM_L2,
) -> Points:
    """Nearest-neighbour descriptor matches that pass a ratio test, most distinctive first.

    Args:
        feat1, feat2: ``(xy, desc)`` of the two images, from :func:`sift_features` (or :func:`orb_features`).
        ratio: a match is kept if its distance is below ``ratio`` times that of the second-nearest descriptor.
        norm: descriptor distance, ``cv2.NORM_L2`` (SIFT) or ``cv2.NORM_HAMMING`` (ORB's binary descriptors).
        decay_every: ``None``: Lowe's test with a fixed ``ratio``. ``k``: the authors' schedule, matches visited in
            query order against ``ratio / (1 + accepted // k)``.

    Returns:
        pts1, pts2: ``(N, 2)`` float32 pixels of image 1 and image 2, sorted by increasing distance ratio.
    """
    (xy1, d1), (xy2, d2) = feat1, feat2
    if len(d1) == 0 or len(d2) < 2:
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
    knn = cv2.BFMatcher(norm).knnMatch(d1, d2, k=2)
    good = []
    for pair in knn:
        if len(pair) < 2:
            continue
        m, n = pair
        r = m.distance / max(n.distance, 1e-12)
        threshold = ratio if decay_every is None else ratio / (1 + len(good) // decay_every)
        if r < threshold:
            good.append((r, m.queryIdx, m.trainIdx))
    good.sort()
    idx1 = np.array([g[1] for g in good], dtype=np.int64)
    idx2 = np.array([g[2] for g in good], dtype=np.int64)
    return xy1[idx1].reshape(-1, 2), xy2[idx2].reshape(-1, 2)


def sift_matches(img1: np.ndarray, img2: np.ndarray, ratio: float = 0.8, n_features: int = 0) -> Points:
    """SIFT matches of two images with Lowe's ratio test (no geometric verification).

    Args:
        img1, img2: ``(H, W)`` gray or ``(H, W, 3)`` RGB uint8, full resolution.
        ratio, n_features: see :func:`match_features` and :func:`sift_features`.

    Returns:
        pts1, pts2: ``(N, 2)`` float32 pixels of ``img1`` and ``img2``, most distinctive match first.
    """
    return match_features(sift_features(img1, n_features), sift_features(img2, n_features), ratio)


def orb_features(img: np.ndarray, n_features: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    """ORB keypoints and binary descriptors of one image (``xy`` ``(K, 2)`` float32 pixels, ``desc`` ``(K, 32)`` uint8)."""
    keypoints, desc = cv2.ORB_create(nfeatures=n_features).detectAndCompute(to_gray(img), None)
    xy = np.array([k.pt for k in keypoints], dtype=np.float32).reshape(-1, 2)
    return xy, (desc if desc is not None else np.zeros((0, 32), np.uint8))


def orb_matches(img1: np.ndarray, img2: np.ndarray, ratio: float = 0.8, n_features: int = 5000) -> Points:
    """ORB matches of two images with Lowe's ratio test on Hamming distances (no geometric verification).

    Args and returns as :func:`sift_matches`; ``n_features`` keypoints per image (ORB needs a cap; 5000).
    """
    return match_features(orb_features(img1, n_features), orb_features(img2, n_features), ratio, norm=cv2.NORM_HAMMING)

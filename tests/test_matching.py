"""Feature matching (SIFT, ORB, the ratio test) and the GT-F filter, on textures with a known shift."""

from __future__ import annotations

import numpy as np
from test_correspondences import F_RECTIFIED, shifted_pair, textured_image

from geo_transfer.matching.features import orb_matches, sift_matches
from geo_transfer.matching.gt_filter import filter_by_gt


def test_sift_matches_recover_a_known_shift():
    # view 2 = view 1 moved left by 7 px: x2 = x1 - 7, y2 = y1
    img1, img2 = shifted_pair(320, 120, 7, seed=1)
    pts1, pts2 = sift_matches(img1, img2, ratio=0.8)
    assert len(pts1) > 50
    d = pts2 - pts1
    assert np.median(np.abs(d[:, 0] + 7)) < 0.1
    assert np.median(np.abs(d[:, 1])) < 0.1
    # unrelated images give few ratio-test survivors
    other = textured_image(320, 120, seed=99)
    assert len(sift_matches(img1, other)[0]) < 0.2 * len(pts1)


def test_filter_by_gt_thresholds_squared_sed_in_mapped_pixels():
    pts1 = np.array([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]])
    # row offsets 0, 0.05 and 0.2 px: SED = 2 * dy² under the rectified F (distance to each line is |dy|)
    pts2 = pts1 + np.array([[3.0, 0.0], [3.0, 0.05], [3.0, 0.2]])
    k1, k2 = filter_by_gt(F_RECTIFIED, pts1, pts2, threshold=0.01)
    np.testing.assert_array_equal(k1, pts1[:2])
    np.testing.assert_array_equal(k2, pts2[:2])
    # measured after doubling both images: SED x 4, so 0.05 px (SED 0.02 at scale 2) fails a 0.01 threshold
    A = np.diag([2.0, 2.0, 1.0])
    k1, _ = filter_by_gt(F_RECTIFIED, pts1, pts2, threshold=0.01, A1=A, A2=A)
    np.testing.assert_array_equal(k1, pts1[:1])
    # the points returned are the unmapped inputs
    k1, _ = filter_by_gt(F_RECTIFIED, pts1, pts2, threshold=1.0, A1=A, A2=A)
    np.testing.assert_array_equal(k1, pts1)



def test_orb_matches_are_consistent_with_a_known_shift():
    rng = np.random.default_rng(0)
    img = (rng.random((64, 64)) * 255).astype(np.uint8)
    img = np.kron(img, np.ones((4, 4), np.uint8))  # 256x256 blocks: corners for ORB and SIFT
    shifted = np.roll(img, (5, 9), axis=(0, 1))
    for match in (orb_matches, sift_matches):
        p1, p2 = match(img, shifted)
        inside = (p1[:, 0] < 240) & (p1[:, 1] < 240)
        assert inside.sum() > 20
        # Within a pixel: ORB's keypoints of coarser pyramid levels sit on that level's grid (scale 1.2^k).
        assert np.median(np.abs(p2[inside] - p1[inside] - [9, 5]), axis=0).max() < 1.0, match.__name__

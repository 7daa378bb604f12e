"""The correspondences of real pairs (matching parameters, the on-disk cache, live matching), on synthetic shifted
textures. The matcher and the GT filter themselves are tested in ``test_matching.py``."""

from __future__ import annotations

import logging
import os

import cv2
import numpy as np
import pytest

from geo_transfer.data.pairs.correspondences import (
    CorrespondenceCache,
    CorrespondenceConfig,
    LiveCorrespondences,
    PointRequest,
    match_pair,
)

# Rectified stereo: x2ᵀ F x1 = y1 - y2 (up to sign), i.e. corresponding points share their row.
F_RECTIFIED = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def textured_image(width: int, height: int, seed: int) -> np.ndarray:
    """``(height, width)`` uint8 blob texture with plenty of SIFT keypoints."""
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, size=(height // 7 + 1, width // 7 + 1)).astype(np.float32)
    img = cv2.resize(noise, (width + 8, height + 8), interpolation=cv2.INTER_CUBIC)[4 : 4 + height, 4 : 4 + width]
    return np.clip(cv2.GaussianBlur(img, (0, 0), 1.0), 0, 255).astype(np.uint8)


def shifted_pair(width: int, height: int, shift: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Two views of one fronto-parallel texture: view 2 is view 1 moved ``shift`` pixels to the left."""
    wide = textured_image(width + shift, height, seed)
    return wide[:, :width].copy(), wide[:, shift:].copy()


def write_pair(tmp_path, name: str, shift: int = 6, seed: int = 0, size=(320, 120)):
    a, b = shifted_pair(*size, shift, seed)
    f1, f2 = tmp_path / f"{name}_1.png", tmp_path / f"{name}_2.png"
    cv2.imwrite(str(f1), a)
    cv2.imwrite(str(f2), b)
    return str(f1), str(f2)


def test_config_rejects_unknown_and_out_of_range_keys():
    with pytest.raises(ValueError, match="unknown keys.*'ratoi'"):
        CorrespondenceConfig.from_dict({"ratoi": 0.7})
    with pytest.raises(ValueError, match="ratio"):
        CorrespondenceConfig.from_dict({"ratio": 1.5})


def _requests(tmp_path, n=3):
    out = []
    for i in range(n):
        f1, f2 = write_pair(tmp_path, f"p{i}", seed=i)
        out.append(PointRequest("seq", f1, f2, F_RECTIFIED, (320, 120), (320, 120)))
    return out


def test_cache_builds_once_and_reloads(tmp_path):
    cfg = CorrespondenceConfig()
    reqs = _requests(tmp_path)
    cache = CorrespondenceCache(tmp_path / "cache", "toy", cfg, 256, {"pairing": "stereo"})
    first = cache.get(reqs)
    assert cache.computed == 3 and cache.loaded == 0
    path = cache.path("seq")
    assert path.is_file()
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]  # written through a rename
    mtime = path.stat().st_mtime_ns

    again = CorrespondenceCache(tmp_path / "cache", "toy", cfg, 256, {"pairing": "stereo"})
    second = again.get(reqs)
    assert again.computed == 0 and again.loaded == 3
    assert path.stat().st_mtime_ns == mtime
    for (a1, a2), (b1, b2) in zip(first, second, strict=True):
        np.testing.assert_array_equal(a1, b1)
        np.testing.assert_array_equal(a2, b2)
    # every stored match is consistent with the GT F, and there are enough of them
    for p1, p2 in second:
        assert len(p1) > 20
        assert np.abs(p1[:, 1] - p2[:, 1]).max() < 0.15


def test_cache_key_changes_with_every_parameter(tmp_path):
    base = CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(), 256, {"pairing": "stereo", "frame_gap": None})
    variants = [
        CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(ratio=0.7), 256, {"pairing": "stereo", "frame_gap": None}),
        CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(n_features=500), 256, {"pairing": "stereo", "frame_gap": None}),
        CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(sed_threshold=0.1), 256, {"pairing": "stereo", "frame_gap": None}),
        CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(max_points=64), 256, {"pairing": "stereo", "frame_gap": None}),
        CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(), 320, {"pairing": "stereo", "frame_gap": None}),
        CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(), 256, {"pairing": "sequential", "frame_gap": 1}),
        CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(), 256, {"pairing": "sequential", "frame_gap": 2}),
        CorrespondenceCache(tmp_path, "other", CorrespondenceConfig(), 256, {"pairing": "stereo", "frame_gap": None}),
    ]
    paths = {base.path("00")} | {v.path("00") for v in variants}
    assert len(paths) == len(variants) + 1
    # the loader-only switch does not change what is stored
    same = CorrespondenceCache(tmp_path, "toy", CorrespondenceConfig(cache=False), 256, {"pairing": "stereo", "frame_gap": None})
    assert same.path("00") == base.path("00")


def test_changed_file_or_f_rematches_only_that_pair(tmp_path):
    reqs = _requests(tmp_path)
    CorrespondenceCache(tmp_path / "c", "toy", CorrespondenceConfig(), 256).get(reqs)
    # rewrite one image with other content (new size/mtime) and change the GT F of another pair
    a, _ = shifted_pair(320, 120, 6, seed=50)
    cv2.imwrite(reqs[0].file2, a)
    st = os.stat(reqs[0].file2)
    os.utime(reqs[0].file2, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    reqs[1] = PointRequest("seq", reqs[1].file1, reqs[1].file2, F_RECTIFIED + 1e-3, (320, 120), (320, 120))
    cache = CorrespondenceCache(tmp_path / "c", "toy", CorrespondenceConfig(), 256)
    cache.get(reqs)
    assert cache.computed == 2 and cache.loaded == 1


def test_damaged_cache_is_rebuilt(tmp_path, caplog):
    reqs = _requests(tmp_path, n=1)
    cache = CorrespondenceCache(tmp_path / "c", "toy", CorrespondenceConfig(), 256)
    cache.get(reqs)
    cache.path("seq").write_bytes(b"not an npz")
    fresh = CorrespondenceCache(tmp_path / "c", "toy", CorrespondenceConfig(), 256)
    with caplog.at_level(logging.WARNING):
        fresh.get(reqs)
    assert fresh.computed == 1
    assert "unreadable correspondence cache" in caplog.text


def test_live_correspondences_equal_cached_ones(tmp_path):
    reqs = _requests(tmp_path, n=2)
    cfg = CorrespondenceConfig(max_points=40)
    cached = CorrespondenceCache(None, "toy", cfg, 256).get(reqs)
    live = LiveCorrespondences(reqs, cfg, 256)
    for i in range(2):
        np.testing.assert_array_equal(live[i][0], cached[i][0])
        np.testing.assert_array_equal(live[i][1], cached[i][1])
        assert len(live[i][0]) == 40  # max_points caps the stored matches
    np.testing.assert_array_equal(match_pair(reqs[0], cfg, 256)[0], cached[0][0])

# SIFT correspondences of real F pairs, filtered by the GT F and cached (geo_transfer/data/pairs/correspondences.py).
# Shared by the real F data sets (in their defaults: `- _correspondences@correspondences`).
cache: true              # false: SIFT on every item (slow; only to measure the loader)
ratio: 0.8               # Lowe's ratio test (ours). The authors' FunMatrix.py get_keypoints: ratio 0.3 (params.py
ratio_decay_every: null  # EPIPOLAR_THRESHOLD), divided by 1 + accepted // 15: ratio=0.3 ratio_decay_every=15. On the
                         # KITTI slice that leaves 0-5 matches per stereo pair after the SED filter (< min_points)
n_features: 0            # SIFT keypoints per image (0 = all)
sed_threshold: 0.01      # paper and authors (params.py SED_TRIM_THRESHOLD = 0.01): squared SED under the GT F, px^2
sed_resolution: full     # of the full-resolution images (authors) | resized: of the 256x256 resize (~2x looser on KITTI)
max_points: null         # no cap (authors); a number keeps the most distinctive matches of each pair
min_points: 8            # pairs with fewer matches are skipped at setup and counted
threads: null            # SIFT threads while building the cache (null = all cores, at most 8)
lock_timeout: 600        # s a run waits for another that builds the same cache group, from its last progress

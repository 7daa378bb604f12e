"""Every data path takes its training subset through one method: the same items as :func:`few_shot_subset`.

Rigid tiles (``data=sample task=rigid``), planar F scenes (``data=sample task=fmatrix``) and real F pairs
(KITTI layout, ``subset_mode=random``) each pick, for a pool, ``n``, ``split`` and ``subset_seed``, exactly
the items :func:`~geo_transfer.data.pairs.subsets.few_shot_subset` gives on the pool's parts, in the same order.
"""

from __future__ import annotations

import pytest
from test_data_kitti import kitti_dm, make_kitti

from geo_transfer.data.pairs.base import PairDataModule
from geo_transfer.data.pairs.subsets import contiguous_parts, few_shot_subset, random_parts, subset_indices
from geo_transfer.data.sample.planar_datamodule import PlanarDataModule
from geo_transfer.data.sample.sample_datamodule import SampleDataModule

CASES = [(None, 0), (3, 1), (2, 0)]  # (n, split)
SEED = 5
PHOTOS = dict(train_photos=["astronaut", "camera"], val_photos=["clock"], test_photos=["coffee"])


def test_rigid_tiles():
    for n, split in CASES:
        dm = SampleDataModule(**PHOTOS, tile_stride=128, n=n, split=split, n_splits=2, subset_seed=SEED, num_workers=0)
        dm.setup()
        pool = len(dm.train_set.images)
        expected = few_shot_subset(random_parts(pool, 2, SEED), n, split, SEED)
        assert dm.train_set.indices.tolist() == expected.tolist()


def test_planar_scenes():
    for n, split in CASES:
        dm = PlanarDataModule(**PHOTOS, scene={"train_scenes": 10, "val_scenes": 1, "test_scenes": 1}, n=n,
                              split=split, n_splits=2, subset_seed=SEED, num_workers=0)
        dm.setup()
        expected = few_shot_subset(random_parts(10, 2, SEED), n, split, SEED)
        assert [r.meta["frame1"] for r in dm.train_set.records] == expected.tolist()


def test_real_f_pairs(tmp_path):
    make_kitti(tmp_path, n_frames=12)  # one sequence of 12 stereo pairs, cut into 3 contiguous parts
    for n, split in CASES:
        dm = kitti_dm(tmp_path, tmp_path / "cache", n=n, split=split, subset_mode="random", subset_seed=SEED,
                      correspondences={"cache": False})  # no matching: every pair is usable, none replaced
        dm.setup()
        expected = few_shot_subset(contiguous_parts([12], 3), n, split, SEED)
        assert [r.meta["frame1"] for r in dm.train_set.records] == expected.tolist()


def test_the_method_refuses_what_the_pool_cannot_give():
    dm = PairDataModule(n=6, split=0, subset_seed=SEED)
    with pytest.raises(ValueError, match="data.n=6 is larger than the 5 training pairs available in split 0"):
        dm.train_subset(random_parts(10, 2, SEED))


def test_window_mode_needs_sequences_and_shares_n_between_them():
    dm = PairDataModule(n=4, split=0, subset_seed=SEED)
    dm.subset_mode = "window"  # as the F modules of real sequences set it from data.subset_mode
    with pytest.raises(ValueError, match="use data.subset_mode=random"):
        dm.train_subset(random_parts(10, 2, SEED))
    # sequences a (items 0-5) and b (6-9) in 2 contiguous parts: part 0 is a's 0-2 and b's 6-7
    windows = dm.train_subset(contiguous_parts([6, 4], 2), ["a"] * 6 + ["b"] * 4)
    assert [w.order.tolist() for w in windows] == [[0, 1, 2], [6, 7]]  # split 0 grows from the head
    # 4 seats by Sainte-Lague over sizes 3, 2: a (3/0.5), b (2/0.5), a (3/1.5 > 2/1.5), b (2/1.5 > 3/2.5)
    assert [w.quota for w in windows] == [2, 2] and subset_indices(windows).tolist() == [0, 1, 6, 7]

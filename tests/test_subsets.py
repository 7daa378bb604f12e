"""Few-shot subsets: nested across sizes, disjoint across splits, clear errors."""

import numpy as np
import pytest

from geo_transfer.data.pairs.subsets import contiguous_parts, few_shot_subset, random_parts


@pytest.mark.parametrize("make_parts", [lambda: random_parts(300, 3, seed=4), lambda: contiguous_parts([120, 90, 90], 3)])
def test_nested_and_disjoint(make_parts):
    parts = make_parts()
    assert sorted(np.concatenate(parts).tolist()) == list(range(300))
    sizes = [8, 32, 64, 100]
    subsets = {(s, n): few_shot_subset(parts, n, s, seed=0) for s in range(3) for n in sizes}
    for s in range(3):
        for small, large in zip(sizes, sizes[1:], strict=False):
            assert set(subsets[s, small]) <= set(subsets[s, large])
        assert len(set(subsets[s, 100])) == 100
    for n in sizes:
        for s1 in range(3):
            for s2 in range(s1 + 1, 3):
                assert not set(subsets[s1, n]) & set(subsets[s2, 100])
    np.testing.assert_array_equal(few_shot_subset(parts, 32, 1, 0), subsets[1, 32])  # reproducible


def test_contiguous_parts_keep_chunks_of_each_sequence():
    parts = contiguous_parts([6, 3], 3)
    assert [p.tolist() for p in parts] == [[0, 1, 6], [2, 3, 7], [4, 5, 8]]


def test_errors_name_the_values():
    parts = random_parts(10, 2)
    with pytest.raises(ValueError, match=r"data.n=6 is larger than the 5 training pairs available in split 0"):
        few_shot_subset(parts, 6, 0)
    with pytest.raises(ValueError, match=r"data.split=2 is out of range"):
        few_shot_subset(parts, 2, 2)
    assert len(few_shot_subset(parts, None, 1)) == 5

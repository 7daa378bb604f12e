"""KITTI Odometry: file parsers, pairs, items and setup errors (synthetic layouts), and the real slice of sequence 01."""

from __future__ import annotations

import logging
import shutil

import cv2
import numpy as np
import pytest
import torch
from test_correspondences import textured_image

from geo_transfer.data.kitti.kitti_datamodule import KittiDataModule
from geo_transfer.data.kitti.kitti_io import read_kitti_calib, read_kitti_poses, read_kitti_times
from geo_transfer.geometry.epipolar import symmetric_epipolar_error

P0_LINE = "P0: 7.188560e+02 0 6.071928e+02 0 0 7.188560e+02 1.852157e+02 0 0 0 1 0"


# -- parsers ---------------------------------------------------------------------------------------------------


def test_read_kitti_calib_without_trailing_newline(tmp_path):
    path = tmp_path / "calib.txt"
    p1 = "P1: 7.188560e+02 0 6.071928e+02 -3.861448e+02 0 7.188560e+02 1.852157e+02 0 0 0 1 0"
    path.write_text(f"{P0_LINE}\n{p1}\nTr: 1 0 0 0 0 1 0 0 0 0 1 0")
    calib = read_kitti_calib(path)
    assert sorted(calib) == ["P0", "P1", "Tr"]
    assert calib["P1"].shape == (3, 4)
    assert calib["P1"][0, 3] == pytest.approx(-386.1448)
    assert calib["P0"][1, 2] == pytest.approx(185.2157)


@pytest.mark.parametrize(
    "bad_line, message",
    [
        ("P1: 1 2 3", r"line 2: expected .*12 numbers.*got 3 numbers"),
        ("P1: 1 2 3 4 5 6 7 8 9 10 11 x", r"line 2: 'x' is not a number"),
        ("P1 1 2 3 4 5 6 7 8 9 10 11 12", r"line 2: expected 'NAME: 12 numbers'"),
        ("P0: 1 2 3 4 5 6 7 8 9 10 11 12", r"line 2: P0 appears twice"),
    ],
)
def test_read_kitti_calib_names_the_malformed_line(tmp_path, bad_line, message):
    path = tmp_path / "calib.txt"
    path.write_text(f"{P0_LINE}\n{bad_line}\n")
    with pytest.raises(ValueError, match=message) as err:
        read_kitti_calib(path)
    assert str(path) in str(err.value)


def test_read_kitti_poses_and_times(tmp_path):
    poses = np.arange(36, dtype=float).reshape(3, 12)
    path = tmp_path / "00.txt"
    path.write_text("\n".join(" ".join(f"{v:e}" for v in row) for row in poses) + "\n\n")
    out = read_kitti_poses(path)
    assert out.shape == (3, 3, 4)
    np.testing.assert_array_equal(out[1], poses[1].reshape(3, 4))
    times = tmp_path / "times.txt"
    times.write_text("0.000000e+00\n1.037595e-01\n")
    np.testing.assert_allclose(read_kitti_times(times), [0.0, 0.1037595])


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", r"line 2: expected 12 numbers .*got 11"),
        ("1 0 0 0 0 1 0 0 0 0 1 0\n\n1 0 0 0 0 1 0 0 0 0 1 0\n", r"line 2: blank line"),
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 nan?\n", r"line 2: 'nan\?' is not a number"),
        ("", r"is empty"),
    ],
)
def test_read_kitti_poses_names_the_malformed_line(tmp_path, text, message):
    path = tmp_path / "00.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        read_kitti_poses(path)


def test_read_kitti_files_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="calib"):
        read_kitti_calib(tmp_path / "calib.txt")
    with pytest.raises(FileNotFoundError, match="poses"):
        read_kitti_poses(tmp_path / "00.txt")


# -- a synthetic sequence in the original layout -----------------------------------------------------------------
#
# One fronto-parallel texture at depth Z seen by rectified cameras with f = 200 px: the stereo baseline and the
# per-frame motion (along +x) are both 0.5 m, so both shift the texture by d = f * 0.5 / Z = 6 px to the left.

W, H, D, F_PX, STEP = 320, 120, 6, 200.0, 0.5


def make_kitti(root, seq="00", n_frames=12, poses=None, seed=0):
    seq_dir = root / "sequences" / seq
    for cam in ("image_0", "image_1"):
        (seq_dir / cam).mkdir(parents=True, exist_ok=True)
    strip = textured_image(W + (n_frames + 1) * D, H, seed)
    for i in range(n_frames):
        cv2.imwrite(str(seq_dir / "image_0" / f"{i:06d}.png"), strip[:, i * D : i * D + W])
        cv2.imwrite(str(seq_dir / "image_1" / f"{i:06d}.png"), strip[:, (i + 1) * D : (i + 1) * D + W])
    cx, cy = (W - 1) / 2, (H - 1) / 2
    P = lambda tx: f"{F_PX} 0 {cx} {tx} 0 {F_PX} {cy} 0 0 0 1 0"  # noqa: E731
    (seq_dir / "calib.txt").write_text(f"P0: {P(0)}\nP1: {P(-F_PX * STEP)}\nP2: {P(0)}\nP3: {P(0)}\nTr: {P(0)}")
    (seq_dir / "times.txt").write_text("".join(f"{0.1 * i:e}\n" for i in range(n_frames)))
    if poses is None:
        poses = [np.hstack([np.eye(3), [[STEP * i], [0], [0]]]) for i in range(n_frames)]
    (root / "poses").mkdir(exist_ok=True)
    (root / "poses" / f"{seq}.txt").write_text("".join(" ".join(f"{v:e}" for v in np.ravel(p)) + "\n" for p in poses))
    return root


def kitti_dm(root, cache_dir, **overrides):
    kwargs = dict(
        root=str(root), train_sequences=["00"], val_sequences=["00"], test_sequences=["00"], pairing="stereo",
        n=None, n_splits=3, val_size=4, test_size=4, cache_dir=str(cache_dir), num_workers=0, batch_size=4,
        mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5),
    )
    kwargs.update(overrides)
    return KittiDataModule(**kwargs)


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory):
    return make_kitti(tmp_path_factory.mktemp("kitti"))


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


RECTIFIED = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]) / 2**0.5


@pytest.mark.parametrize("pairing", ["stereo", "sequential"])
def test_items_have_the_rectified_f_and_points_mapped_to_the_crop(synthetic_root, cache_dir, pairing):
    dm = kitti_dm(synthetic_root, cache_dir, pairing=pairing)
    dm.setup()
    for ds in (dm.train_set, dm.val_set):
        for i in range(len(ds)):
            item = ds[i]
            assert item["img1"].shape == item["img2"].shape == (3, 224, 224)
            assert item["F"].dtype == torch.float32
            # Horizontal motion stays horizontal under the same resize and crop of both images.
            torch.testing.assert_close(item["F"], RECTIFIED, atol=1e-6, rtol=0)
            p1, p2 = item["pts1"], item["pts2"]
            assert len(p1) > 20
            assert ((p1 >= -0.5) & (p1 <= 223.5)).all() and ((p2 >= -0.5) & (p2 <= 223.5)).all()
            # The 6 px shift becomes 6 * 256 / 320 = 4.8 px after the resize; rows agree.
            assert torch.median(p1[:, 0] - p2[:, 0]).item() == pytest.approx(D * 256 / W, abs=0.05)
            # SED = 2 dy^2 < 0.01 px^2 at full resolution (sed_resolution=full), scaled by 256 / H into the crop.
            assert torch.abs(p1[:, 1] - p2[:, 1]).max().item() < (0.01 / 2) ** 0.5 * 256 / H + 1e-4
    meta = dm.val_set[0]["meta"]
    assert (meta["camera1"], meta["camera2"]) == (("image_0", "image_1") if pairing == "stereo" else ("image_0", "image_0"))
    assert meta["frame2"] - meta["frame1"] == (0 if pairing == "stereo" else 1)
    assert meta["crop_xy"] == (16, 16)


def test_sequential_relative_pose_maps_points_between_cameras(tmp_path):
    # Poses with rotation: a world point seen from camera i must map to camera i + gap by X2 = R X1 + t.
    rng = np.random.default_rng(0)
    poses = []
    for _i in range(6):
        R = cv2.Rodrigues(rng.normal(scale=0.2, size=3))[0]
        poses.append(np.hstack([R, rng.normal(size=(3, 1))]))
    make_kitti(tmp_path, n_frames=6, poses=poses)
    dm = kitti_dm(tmp_path, tmp_path / "c", pairing="sequential", frame_gap=2)
    pairs = dm.sequence_pairs(tmp_path, "00")
    assert [(p.frame1, p.frame2) for p in pairs] == [(0, 2), (1, 3), (2, 4), (3, 5)]
    poses = np.loadtxt(tmp_path / "poses/00.txt").reshape(-1, 3, 4)  # as written (6 significant digits)
    X = rng.normal(size=3)
    for p in pairs:
        to_cam = lambda T: np.linalg.inv(np.vstack([T, [0, 0, 0, 1]]))  # noqa: E731
        X1 = (to_cam(poses[p.frame1]) @ np.append(X, 1))[:3]
        X2 = (to_cam(poses[p.frame2]) @ np.append(X, 1))[:3]
        # 1e-6: the printed rotations are orthonormal to ~1e-7, and the pose inverse uses the transpose
        np.testing.assert_allclose(p.R @ X1 + p.t, X2, atol=1e-6)


def test_collate_and_fundamental_matrices(synthetic_root, cache_dir):
    dm = kitti_dm(synthetic_root, cache_dir)
    dm.setup()
    batch = next(iter(dm.val_dataloader()))
    assert batch["img1"].shape == (4, 3, 224, 224) and batch["F"].shape == (4, 3, 3)
    n = batch["pts_mask"].sum(dim=1)
    assert batch["pts1"].shape[1] == n.max() and (n > 20).all()
    assert len(batch["meta"]) == 4
    Fs = dm.val_set.fundamental_matrices()
    assert Fs.shape == (len(dm.val_set), 3, 3)
    torch.testing.assert_close(Fs, torch.stack([dm.val_set[i]["F"] for i in range(len(dm.val_set))]))


def test_val_size_takes_evenly_spaced_pairs(synthetic_root, cache_dir):
    dm = kitti_dm(synthetic_root, cache_dir, val_size=4, test_size=None)
    dm.setup()
    assert [dm.val_set[i]["meta"]["frame1"] for i in range(4)] == [0, 4, 7, 11]
    assert len(dm.test_set) == 12
    d = dm.describe()
    assert (d["pairing"], d["n_train"], d["n_val"], d["n_test"]) == ("stereo", 4, 4, 12)


def test_few_shot_subsets_are_nested_disjoint_and_contiguous(synthetic_root, cache_dir):
    def frames(n, split):
        dm = kitti_dm(synthetic_root, cache_dir, n=n, split=split)
        dm.setup()
        return [dm.train_set[i]["meta"]["frame1"] for i in range(len(dm.train_set))]

    small, large = frames(2, 0), frames(3, 0)
    assert len(small) == 2 and small == large[:2]
    parts = [set(frames(None, s)) for s in range(3)]
    # 12 frames cut into 3 contiguous chunks of 4 (paper)
    assert parts == [set(range(0, 4)), set(range(4, 8)), set(range(8, 12))]
    with pytest.raises(ValueError, match="data.n=5 is larger than the 4"):
        frames(5, 0)


def test_second_setup_reads_the_cache(synthetic_root, tmp_path):
    dm = kitti_dm(synthetic_root, tmp_path)
    dm.setup()
    assert dm.correspondence_stats["computed"] > 0
    files = sorted((tmp_path / "correspondences").iterdir())
    mtimes = [f.stat().st_mtime_ns for f in files]
    again = kitti_dm(synthetic_root, tmp_path)
    again.setup()
    assert again.correspondence_stats == {"computed": 0, "loaded": dm.correspondence_stats["loaded"] + dm.correspondence_stats["computed"]}
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    torch.testing.assert_close(again.val_set[1]["pts1"], dm.val_set[1]["pts1"])


def test_uncached_loader_matches_every_item_with_sift(synthetic_root, cache_dir):
    cached = kitti_dm(synthetic_root, cache_dir)
    cached.setup()
    live = kitti_dm(synthetic_root, cache_dir, correspondences={"cache": False})
    live.setup()
    assert live.correspondence_stats == {}
    for i in range(len(cached.val_set)):
        torch.testing.assert_close(live.val_set[i]["pts1"], cached.val_set[i]["pts1"])
        torch.testing.assert_close(live.val_set[i]["F"], cached.val_set[i]["F"])


def test_pairs_without_usable_correspondences_are_skipped_and_replaced(tmp_path, caplog):
    make_kitti(tmp_path)
    # frame 2's right image shows another texture: no match agrees with the GT F
    cv2.imwrite(str(tmp_path / "sequences/00/image_1/000002.png"), textured_image(W, H, seed=77))
    dm = kitti_dm(tmp_path, tmp_path / "c", n=4, n_splits=1, val_size=None, test_size=None)
    with caplog.at_level(logging.WARNING):
        dm.setup()
    assert len(dm.train_set) == 4  # the unusable pair was replaced by the next of the split's order
    assert 2 not in [dm.val_set[i]["meta"]["frame1"] for i in range(len(dm.val_set))]
    assert len(dm.val_set) == 11
    assert dm.describe()["skipped_no_points"] >= 2  # val and test (and train if drawn)
    assert "fewer than 8 correspondences" in caplog.text


def test_stationary_pairs_are_skipped_and_counted(tmp_path, caplog):
    poses = [np.hstack([np.eye(3), [[STEP * min(i, 6)], [0], [0]]]) for i in range(12)]  # stops at frame 6
    make_kitti(tmp_path, poses=poses)
    dm = kitti_dm(tmp_path, tmp_path / "c", pairing="sequential", n_splits=1, val_size=None, test_size=None)
    with caplog.at_level(logging.WARNING):
        dm.setup()
    assert sorted(dm.val_set[i]["meta"]["frame1"] for i in range(len(dm.val_set))) == list(range(6))
    assert dm.describe()["skipped_degenerate"] == 3 * 5
    assert "skipped 5 of 11 pairs with a baseline under min_baseline=0.1" in caplog.text

    still = [np.hstack([np.eye(3), np.zeros((3, 1))])] * 12
    make_kitti(tmp_path, poses=still)
    with pytest.raises(ValueError, match="all 11 pairs have a baseline under min_baseline"):
        kitti_dm(tmp_path, tmp_path / "c", pairing="sequential").setup()


def test_setup_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"does not exist; expected .*sequences/NN"):
        kitti_dm(tmp_path / "nowhere", tmp_path / "c").setup()
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="has no sequences/ folder"):
        kitti_dm(tmp_path / "empty", tmp_path / "c").setup()

    root = make_kitti(tmp_path / "k")
    (root / "sequences/00/image_1/000005.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"image_1/000005.png \(1 of the 12 frames"):
        kitti_dm(root, tmp_path / "c").setup()

    root = make_kitti(tmp_path / "k2")
    lines = (root / "poses/00.txt").read_text().splitlines()
    (root / "poses/00.txt").write_text("\n".join(lines[:9]))
    with pytest.raises(ValueError, match=r"00.txt has 9 poses but sequence 00 has 12 frames"):
        kitti_dm(root, tmp_path / "c", pairing="sequential").setup()
    kitti_dm(root, tmp_path / "c", pairing="stereo").setup()  # stereo pairs need no poses

    root = make_kitti(tmp_path / "k3")
    cv2.imwrite(str(root / "sequences/00/image_1/000000.png"), textured_image(W - 2, H, 0))
    with pytest.raises(ValueError, match=r"differ in size: .*image_0/000000.png is 320x120, .*image_1/000000.png is 318x120"):
        kitti_dm(root, tmp_path / "c", n_splits=1).setup()

    with pytest.raises(ValueError, match="two-digit"):
        kitti_dm(root, tmp_path / "c", train_sequences=["seq0"])
    assert kitti_dm(root, tmp_path / "c", train_sequences=[0]).sequences["train"] == ["00"]  # YAML's 00


# -- the real slice: sequence 01, frames 0-20 ---------------------------------------------------------------------


def independent_sed(item, file1, file2, size=256):
    """Median squared SED (224-px crop pixels) of OpenCV SIFT matches of the full-resolution files under item["F"]."""
    sift = cv2.SIFT_create()
    g1, g2 = cv2.imread(str(file1), cv2.IMREAD_GRAYSCALE), cv2.imread(str(file2), cv2.IMREAD_GRAYSCALE)
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(d1, d2, k=2) if m.distance < 0.8 * n.distance]
    x0, y0 = item["meta"]["crop_xy"]
    h, w = g1.shape

    def to_crop(kps, idx):
        p = np.array([kps[i].pt for i in idx], dtype=np.float64)
        return np.stack([(p[:, 0] + 0.5) * size / w - 0.5 - x0, (p[:, 1] + 0.5) * size / h - 0.5 - y0], axis=1)

    p1 = to_crop(k1, [m.queryIdx for m in good])
    p2 = to_crop(k2, [m.trainIdx for m in good])
    inside = ((p1 >= 0) & (p1 < 224)).all(1) & ((p2 >= 0) & (p2 < 224)).all(1)
    p1, p2 = p1[inside], p2[inside]
    assert len(p1) > 100

    def sed(F):
        x1 = np.c_[p1, np.ones(len(p1))]
        x2 = np.c_[p2, np.ones(len(p2))]
        l2, l1 = x1 @ F.T, x2 @ F
        r = (x2 * l2).sum(1)
        return np.median(r**2 * (1 / (l1[:, :2] ** 2).sum(1) + 1 / (l2[:, :2] ** 2).sum(1)))

    return sed


@pytest.fixture(scope="module")
def real_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("kitti_real_cache")


def real_dm(root, cache, **overrides):
    kwargs = dict(train_sequences=["01"], val_sequences=["01"], test_sequences=["01"], frame_range=[0, 21],
                  val_size=4, test_size=3)
    return kitti_dm(root, cache, **{**kwargs, **overrides})


@pytest.mark.realdata
@pytest.mark.parametrize("pairing", ["stereo", "sequential"])
def test_real_gt_f_agrees_with_independent_sift_matches(shared_data, real_cache, pairing):
    root = shared_data / "kitti_odometry"
    dm = real_dm(root, real_cache, pairing=pairing)
    dm.setup()
    if pairing == "sequential":
        # control: the pose pair i -> i + 10 (as in SOURCES.md), F only, nothing matched
        far = real_dm(root, real_cache, pairing=pairing, frame_gap=10, val_size=None, correspondences={"cache": False})
        far.setup()
        far_F = far.val_set.fundamental_matrices().double().numpy()
    seq = root / "sequences/01"
    for i in range(len(dm.val_set)):
        item = dm.val_set[i]
        m = item["meta"]
        sed = independent_sed(item, seq / m["camera1"] / f"{m['frame1']:06d}.png", seq / m["camera2"] / f"{m['frame2']:06d}.png")
        gt = sed(item["F"].double().numpy())
        assert gt < 1.0  # px², 224-px crops
        # the same matches clearly reject a wrong F: rows offset by 2 px (y2 = y1 + 2), or the motion over 10 frames
        wrong = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 2.0]]) if pairing == "stereo" else far_F[min(m["frame1"], 10)]
        assert sed(wrong) > 5 * gt
        # the item's own points lie on their epipolar lines (filtered at 0.01 px²)
        e = symmetric_epipolar_error(item["F"].double(), item["pts1"].double(), item["pts2"].double())
        assert len(e) >= 8 and e.max() < 0.0101
    assert dm.describe()["pairing"] == pairing


@pytest.mark.realdata
def test_real_cache_is_reused_by_a_second_setup(shared_data, real_cache):
    root = shared_data / "kitti_odometry"
    first = real_dm(root, real_cache, pairing="stereo")
    first.setup()  # may come from the test above; either way the next setup must not match anything
    files = sorted((real_cache / "correspondences").glob("kitti-01-*.npz"))
    assert files
    mtimes = [f.stat().st_mtime_ns for f in files]
    second = real_dm(root, real_cache, pairing="stereo")
    second.setup()
    assert second.correspondence_stats["computed"] == 0 and second.correspondence_stats["loaded"] > 0
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    a, b = first.train_set[0], second.train_set[0]
    assert a["meta"]["frame1"] == b["meta"]["frame1"]
    torch.testing.assert_close(a["F"], b["F"])


@pytest.mark.realdata
def test_real_layout_errors(shared_data, tmp_path):
    root = shared_data / "kitti_odometry"
    # times.txt lists all 1101 frames of sequence 01 but the slice holds 21
    with pytest.raises(FileNotFoundError, match=r"image_0/000021.png \(1080 of the 1101 frames"):
        kitti_dm(root, tmp_path, train_sequences=["01"], val_sequences=["01"], test_sequences=["01"]).setup()
    # a truncated copy of the poses beside symlinks to everything else
    (tmp_path / "k/sequences").mkdir(parents=True)
    (tmp_path / "k/sequences/01").symlink_to(root / "sequences/01")
    (tmp_path / "k/poses").mkdir()
    lines = (root / "poses/01.txt").read_text().splitlines()
    (tmp_path / "k/poses/01.txt").write_text("\n".join(lines[:500]) + "\n")
    with pytest.raises(ValueError, match=r"01.txt has 500 poses but sequence 01 has 1101 frames"):
        real_dm(tmp_path / "k", tmp_path / "c", pairing="sequential").setup()
    shutil.rmtree(tmp_path / "k")

"""FlyingThings3D: camera_data.txt and PFM readers, pairs and splits (synthetic layouts), the real SceneFlow slices."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from test_correspondences import textured_image

from geo_transfer.data.flyingthings.flyingthings_datamodule import FlyingThingsDataModule
from geo_transfer.data.flyingthings.sceneflow_io import read_pfm, read_sceneflow_camera_data
from geo_transfer.geometry.camera import blender_to_opencv, relative_pose
from geo_transfer.geometry.epipolar import symmetric_epipolar_error

IDENTITY_ROW = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"


def pose_row(T: np.ndarray) -> str:
    return " ".join(f"{v:.12g}" for v in np.ravel(T))


# -- camera_data.txt ---------------------------------------------------------------------------------------------


def test_read_camera_data(tmp_path):
    T = np.eye(4)
    T[:3, 3] = [1.5, -2.0, 3.0]
    path = tmp_path / "camera_data.txt"
    path.write_text(f"Frame 6\nL {pose_row(T)}\nR {IDENTITY_ROW}\n\nFrame 7\nL {IDENTITY_ROW}\nR {IDENTITY_ROW}\n")
    cams = read_sceneflow_camera_data(path)
    assert sorted(cams) == [6, 7]
    np.testing.assert_array_equal(cams[6]["L"], T)
    assert cams[7]["R"].shape == (4, 4)
    with pytest.raises(KeyError, match=r"camera_data.txt has no camera pose of frame 9; frames present: \[6, 7\]"):
        cams[9]


@pytest.mark.parametrize(
    "text, message",
    [
        (f"Frame six\nL {IDENTITY_ROW}\nR {IDENTITY_ROW}\n", r"line 1: expected 'Frame N'"),
        (f"Frame 6\nL 1 0 0\nR {IDENTITY_ROW}\n", r"line 2: expected .*16 numbers.*got 3"),
        (f"Frame 6\nL {IDENTITY_ROW[:-1]}x\nR {IDENTITY_ROW}\n", r"line 2: 'x' is not a number"),
        (f"L {IDENTITY_ROW}\n", r"line 1: camera line 'L' before any 'Frame N'"),
        (f"Frame 6\nL {IDENTITY_ROW}\nL {IDENTITY_ROW}\n", r"line 3: camera L of frame 6 appears twice"),
        (f"Frame 6\nL {IDENTITY_ROW}\nR {IDENTITY_ROW}\nFrame 6\n", r"line 4: frame 6 appears twice \(first at line 1\)"),
        (f"Frame 6\nL {IDENTITY_ROW}\n\nFrame 7\nL {IDENTITY_ROW}\nR {IDENTITY_ROW}\n", r"line 1: frame 6 has no R camera"),
        (f"Frame 6\nC {IDENTITY_ROW}\n", r"line 2: expected 'Frame N', or 'L'/'R'"),
        ("\n\n", r"holds no frames"),
    ],
)
def test_read_camera_data_names_the_malformed_line(tmp_path, text, message):
    path = tmp_path / "camera_data.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        read_sceneflow_camera_data(path)
    assert str(path) in str(err.value)


# -- PFM ---------------------------------------------------------------------------------------------------------


def write_pfm(path, img: np.ndarray, little: bool = True, header: bytes | None = None) -> None:
    color = img.ndim == 3
    h, w = img.shape[:2]
    data = np.ascontiguousarray(img[::-1]).astype("<f4" if little else ">f4")  # bottom row first
    head = header if header is not None else b"%s\n%d %d\n%s\n" % (b"PF" if color else b"Pf", w, h, b"-1.0" if little else b"1.0")
    path.write_bytes(head + data.tobytes())


@pytest.mark.parametrize("little", [True, False])
def test_read_pfm_both_byte_orders_top_row_first(tmp_path, little):
    img = np.arange(12, dtype=np.float32).reshape(3, 4) * 0.5
    write_pfm(tmp_path / "d.pfm", img, little)
    out = read_pfm(tmp_path / "d.pfm")
    assert out.dtype == np.float32 and out.shape == (3, 4)
    np.testing.assert_array_equal(out, img)
    rgb = np.random.default_rng(0).normal(size=(2, 5, 3)).astype(np.float32)
    write_pfm(tmp_path / "c.pfm", rgb, little)
    np.testing.assert_array_equal(read_pfm(tmp_path / "c.pfm"), rgb)


def test_read_pfm_errors(tmp_path):
    img = np.ones((3, 4), np.float32)
    write_pfm(tmp_path / "bad.pfm", img, header=b"P6\n4 3\n255\n")
    with pytest.raises(ValueError, match="not a PFM file"):
        read_pfm(tmp_path / "bad.pfm")
    write_pfm(tmp_path / "hdr.pfm", img, header=b"Pf\nfour 3\n-1\n")
    with pytest.raises(ValueError, match="malformed PFM header"):
        read_pfm(tmp_path / "hdr.pfm")
    write_pfm(tmp_path / "short.pfm", img, header=b"Pf\n4 4\n-1\n")
    with pytest.raises(ValueError, match=r"truncated PFM; header says 4x4x1 floats, file holds 12"):
        read_pfm(tmp_path / "short.pfm")
    with pytest.raises(FileNotFoundError, match="missing.pfm"):
        read_pfm(tmp_path / "missing.pfm")


# -- a synthetic FlyingThings3D layout ---------------------------------------------------------------------------
#
# Small 320x180 frames of a fronto-parallel texture; the right view is the left one moved 8 px to the left,
# and in every scene the left camera moves along its own x-axis by 0.5 units per frame (Blender poses).

W, H = 320, 180
SMALL = dict(focal_px=300.0, principal_point=(159.5, 89.5), intrinsics_size=(W, H))


def make_flyingthings(root, scenes=(("TRAIN", "A/0000"), ("TRAIN", "A/0001"), ("TRAIN", "B/0005"), ("TEST", "A/0100"),
                                    ("TEST", "B/0101")),
                      frames=range(6, 10), seed=0):
    for k, (split, scene) in enumerate(scenes):
        folder = root / "frames_cleanpass" / split / scene
        (folder / "left").mkdir(parents=True)
        (folder / "right").mkdir()
        strip = textured_image(W + 8 * (len(frames) + 1), H, seed + k)
        lines = []
        for j, f in enumerate(frames):
            cv2.imwrite(str(folder / "left" / f"{f:04d}.png"), cv2.cvtColor(strip[:, 8 * j : 8 * j + W], cv2.COLOR_GRAY2BGR))
            cv2.imwrite(str(folder / "right" / f"{f:04d}.png"), cv2.cvtColor(strip[:, 8 * (j + 1) : 8 * (j + 1) + W], cv2.COLOR_GRAY2BGR))
            T = np.eye(4)
            T[:3, :3] = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0]  # some orientation in the world
            T[:3, 3] = [2.0, 1.0, 3.0] + 0.5 * j * T[:3, 0]
            R = T.copy()
            R[:3, 3] += T[:3, 0]  # the right camera: one unit along the left camera's x-axis
            lines += [f"Frame {f}", f"L {pose_row(T)}", f"R {pose_row(R)}", ""]
        cam = root / "camera_data" / split / scene
        cam.mkdir(parents=True)
        (cam / "camera_data.txt").write_text("\n".join(lines))
    return root


def ft_dm(root, cache_dir, **overrides):
    kwargs = dict(root=str(root), letters=["A", "B"], val_scenes=["A/0001"], pairing="stereo", n=None, n_splits=2,
                  cache_dir=str(cache_dir), num_workers=0, batch_size=2, mean=(0.5,) * 3, std=(0.5,) * 3, **SMALL)
    kwargs.update(overrides)
    return FlyingThingsDataModule(**kwargs)


@pytest.fixture(scope="module")
def ft_root(tmp_path_factory):
    return make_flyingthings(tmp_path_factory.mktemp("ft"))


RECTIFIED = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]) / 2**0.5


@pytest.mark.parametrize("pairing", ["stereo", "sequential"])
def test_items_splits_and_pose_conversion(ft_root, tmp_path, pairing):
    dm = ft_dm(ft_root, tmp_path, pairing=pairing, n_splits=1)
    dm.setup()
    seqs = {s: {ds[i]["meta"]["sequence"] for i in range(len(ds))} for s, ds in
            (("train", dm.train_set), ("val", dm.val_set), ("test", dm.test_set))}
    assert seqs == {"train": {"TRAIN/A/0000", "TRAIN/B/0005"}, "val": {"TRAIN/A/0001"}, "test": {"TEST/A/0100", "TEST/B/0101"}}
    assert len(dm.val_set) == (4 if pairing == "stereo" else 3)
    for i in range(len(dm.val_set)):
        item = dm.val_set[i]
        # motion along the camera's own x-axis: the Blender poses, converted, must give rectified geometry
        torch.testing.assert_close(item["F"], RECTIFIED, atol=1e-6, rtol=0)
        p1, p2 = item["pts1"], item["pts2"]
        assert len(p1) > 20
        assert torch.median(p1[:, 0] - p2[:, 0]).item() == pytest.approx(8 * 256 / W, abs=0.05)
        assert torch.abs(p1[:, 1] - p2[:, 1]).max().item() < 0.1
    pair = dm.scene_pairs(ft_root, "TRAIN", "A/0000")[0]
    # stereo: t = (-1, 0, 0); sequential (0.5 units to the right per frame): t = (-0.5, 0, 0)
    np.testing.assert_allclose(pair.R, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(pair.t, [-1.0 if pairing == "stereo" else -0.5, 0, 0], atol=1e-9)
    assert dm.describe()["pairing"] == pairing


def test_few_shot_parts_are_whole_scenes(ft_root, tmp_path):
    def scenes(split, n=None):
        dm = ft_dm(ft_root, tmp_path, val_scenes=1, split=split, n=n)
        dm.setup()
        return [dm.train_set[i]["meta"]["sequence"] for i in range(len(dm.train_set))]

    a, b = scenes(0), scenes(1)
    assert len(a) == len(b) == 4 and len(set(a)) == len(set(b)) == 1 and set(a) != set(b)
    assert scenes(0, n=2) == a[:2]


def test_val_scenes_by_count_and_errors(ft_root, tmp_path):
    dm = ft_dm(ft_root, tmp_path, val_scenes=1, correspondences={"cache": False})
    dm.setup()
    held = {dm.val_set.records[i].meta["sequence"] for i in range(len(dm.val_set))}
    assert held == {"TRAIN/A/0000"}  # one scene, the first of the evenly spaced ones
    with pytest.raises(ValueError, match=r"val_scenes: \['C/0001'\] are not TRAIN scenes"):
        ft_dm(ft_root, tmp_path, val_scenes=["C/0001"]).setup()
    with pytest.raises(ValueError, match=r"val_scenes=3: expected 0 < val_scenes < 3"):
        ft_dm(ft_root, tmp_path, val_scenes=3).setup()
    with pytest.raises(ValueError, match=r"is 320x180 but the intrinsics .* are for 960x540"):
        ft_dm(ft_root, tmp_path, intrinsics_size=(960, 540)).setup()
    with pytest.raises(FileNotFoundError, match=r"frames_cleanpass/TRAIN/C does not exist"):
        ft_dm(ft_root, tmp_path, letters=["A", "C"]).setup()
    with pytest.raises(FileNotFoundError, match=r"does not exist; expected .*frames_<pass>"):
        ft_dm(tmp_path / "nowhere", tmp_path).setup()


def test_sequential_needs_every_frame_in_camera_data(tmp_path):
    root = make_flyingthings(tmp_path / "ft")
    path = root / "camera_data/TRAIN/A/0000/camera_data.txt"
    path.write_text("\n".join(path.read_text().splitlines()[:8]))  # frames 6 and 7 only
    with pytest.raises(KeyError, match=r"has no camera pose of frame 8; frames present: \[6, 7\]"):
        ft_dm(root, tmp_path / "c", pairing="sequential").setup()
    (root / "frames_cleanpass/TRAIN/B/0005/right/0007.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"B/0005/right/0007.png"):
        ft_dm(root, tmp_path / "c", pairing="stereo").setup()


# -- the real slices: the Sampler's camera files and STTR's FlyingThings3D pair ------------------------------------


@pytest.mark.realdata
@pytest.mark.parametrize("subset, frames", [("FlyingThings3D", [6, 7, 8]), ("Monkaa", [48, 49, 50]), ("Driving", [400, 401, 402])])
def test_real_camera_data_stereo_convention_and_sequential_poses(shared_data, subset, frames):
    cams = read_sceneflow_camera_data(shared_data / "flyingthings3d/Sampler" / subset / "camera_data.txt")
    assert sorted(cams) == frames
    pose = lambda f, c: blender_to_opencv(torch.from_numpy(cams[f][c]))  # noqa: E731
    for f in frames:
        # the data module's fixed stereo geometry (R = I, t = (-1, 0, 0)) is what the dataset's own poses say
        R, t = relative_pose(pose(f, "L"), pose(f, "R"))
        torch.testing.assert_close(R, torch.eye(3, dtype=torch.float64), atol=1e-6, rtol=0)
        torch.testing.assert_close(t, torch.tensor([-1.0, 0.0, 0.0], dtype=torch.float64), atol=1e-5, rtol=0)
    # sequential: poses compose (6 -> 7 -> 8 equals 6 -> 8), and the left camera moves in front of itself little
    a, b, c = frames
    R01, t01 = relative_pose(pose(a, "L"), pose(b, "L"))
    R12, t12 = relative_pose(pose(b, "L"), pose(c, "L"))
    R02, t02 = relative_pose(pose(a, "L"), pose(c, "L"))
    torch.testing.assert_close(R12 @ R01, R02, atol=1e-6, rtol=0)
    torch.testing.assert_close(R12 @ t01 + t12, t02, atol=1e-5, rtol=0)
    assert 0 < torch.linalg.vector_norm(t01) < 5


@pytest.mark.realdata
def test_real_sampler_disparity(shared_data):
    disp = read_pfm(shared_data / "flyingthings3d/Sampler/FlyingThings3D/disparity/0006.pfm")
    assert disp.shape == (540, 960) and np.isfinite(disp).all() and disp.min() > 0


def sttr_layout(shared_data, root):
    """The original layout in ``root`` with symlinks to STTR's repackaged pair (one TRAIN scene twice, one TEST)."""
    src = shared_data / "flyingthings3d/SCENE_FLOW/RGB_cleanpass"
    for split, scene in (("TRAIN", "0032"), ("TRAIN", "0033"), ("TEST", "0032")):
        for side in ("left", "right"):
            folder = root / "frames_cleanpass" / split / "A" / scene / side
            folder.mkdir(parents=True)
            (folder / "0006.png").symlink_to(src / side / "A-0032-0006.png")
    return root


@pytest.mark.realdata
def test_real_stereo_pair_gt_f_against_sift_and_disparity(shared_data, tmp_path):
    root = sttr_layout(shared_data, tmp_path / "ft")
    dm = FlyingThingsDataModule(root=str(root), letters=["A"], val_scenes=["A/0033"], n_splits=1, n=None,
                                cache_dir=str(tmp_path / "cache"), num_workers=0)
    dm.setup()
    item = dm.test_set[0]
    assert item["meta"] == {"sequence": "TEST/A/0032", "frame1": 6, "frame2": 6, "camera1": "left", "camera2": "right",
                            "crop_xy": (16, 16), "index": 0,
                            "file1": str(root / "frames_cleanpass/TEST/A/0032/left/0006.png"),
                            "file2": str(root / "frames_cleanpass/TEST/A/0032/right/0006.png")}
    # independent matches: plain OpenCV SIFT + ratio test on the full-resolution pair, mapped to the crop by hand
    src = shared_data / "flyingthings3d/SCENE_FLOW"
    g1 = cv2.imread(str(src / "RGB_cleanpass/left/A-0032-0006.png"), cv2.IMREAD_GRAYSCALE)
    g2 = cv2.imread(str(src / "RGB_cleanpass/right/A-0032-0006.png"), cv2.IMREAD_GRAYSCALE)
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(d1, d2, k=2) if m.distance < 0.8 * n.distance]
    full1 = np.array([k1[m.queryIdx].pt for m in good])
    full2 = np.array([k2[m.trainIdx].pt for m in good])
    to_crop = lambda p: np.stack([(p[:, 0] + 0.5) * 256 / 960 - 16.5, (p[:, 1] + 0.5) * 256 / 540 - 16.5], 1)  # noqa: E731
    p1, p2 = torch.from_numpy(to_crop(full1)), torch.from_numpy(to_crop(full2))
    inside = ((p1 >= 0) & (p1 < 224)).all(1) & ((p2 >= 0) & (p2 < 224)).all(1)
    assert inside.sum() > 100
    sed = symmetric_epipolar_error(item["F"].double(), p1[inside], p2[inside])
    assert sed.median() < 1.0  # px² in the 224-px crops
    # matches the GT F accepts have the GT disparity: x_left - x_right = disparity(x_left), full-res pixels
    disp = read_pfm(src / "disparity/left/A-0032-0006.pfm")
    ok = (symmetric_epipolar_error(item["F"].double(), p1, p2) < 0.01) & inside
    xl, yl = full1[ok.numpy()].T
    err = np.abs((xl - full2[ok.numpy(), 0]) - disp[np.rint(yl).astype(int), np.rint(xl).astype(int)])
    assert len(err) > 50 and np.median(err) < 1.0
    # the item's own cached points are consistent with the GT F
    assert symmetric_epipolar_error(item["F"].double(), item["pts1"].double(), item["pts2"].double()).max() < 0.0101

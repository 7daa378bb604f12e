"""Synthetic two-view scenes of textured planes, the geometry and rendering of ``data=sample task=fmatrix``.

Each scene is a few rectangles (3-4 by default) at different depths and tilts, textured with crops of the
scikit-image photos of its stage (train, val and test use disjoint photos), seen by two pinhole cameras with
known K, R, t. Every plane is drawn into a view by its plane-induced homography (``cv2.warpPerspective``) and the
planes are composited with a z-buffer, so the F of the two views is exact, and several planes at different
depths make it identifiable from the images. Correspondences are known by construction: points sampled on the
visible planes of view 1 are projected into view 2 and kept where they are inside and unoccluded there.

Geometry: camera 1 is the world frame (OpenCV axes, z forward); camera 2 is at a random centre C2 (any
direction, ``baseline`` long) with a random small rotation, X2 = R X1 + t with t = -R C2; both share one K per
scene (random focal length, principal point near the centre). Views are rendered at ``image_size`` x
``image_size`` and then cropped like the real datasets by
:class:`~geo_transfer.data.pairs.fmatrix_dataset.FundamentalPairDataset`.

Every scene is a pure function of ``(seed, stage, index)`` and the stage's photos; the pool of each stage has a
fixed size (``train_scenes``, ``val_scenes``, ``test_scenes``), and only the scenes a run uses are rendered,
once, into the image cache. Pure functions of numbers and images: the data module that turns the scenes into
datasets is :class:`~geo_transfer.data.sample.planar_datamodule.PlanarDataModule`.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, fields
from functools import partial

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from geo_transfer.data.pairs.images import available_cpus, resize
from geo_transfer.errors import ConfigError
from geo_transfer.geometry.essential import fundamental_from_pose
from geo_transfer.progress import progress

log = logging.getLogger(__name__)

STAGES = ("train", "val", "test")
#: Scenes from which they are drawn and rendered by worker processes (:func:`parallel_workers`).
PARALLEL_FROM = 64


@dataclass(frozen=True)
class PlanarSceneConfig:
    """Parameters of the planar scenes (``data.scene`` overrides these defaults).

    Lengths are in scene units (camera 1 at the origin), angles in degrees, focal lengths in pixels of the
    ``image_size`` views. Ranges are ``(low, high)`` of uniform draws.

    Attributes:
        train_scenes, val_scenes, test_scenes: pool size of each stage.
        n_planes: (min, max) number of planes, background included.
        focal_px: focal length range.
        principal_jitter_px: cx, cy drawn within this distance of the image centre.
        depth: depth range of the foreground planes' centres.
        background_depth: depth range of the background plane, which fills the views.
        plane_size: half-width of a foreground plane as a fraction of the view's half-width at its depth.
        max_tilt_deg: largest angle between a plane's normal and camera 1's optical axis.
        baseline: distance between the camera centres.
        max_rotation_deg: largest rotation angle of camera 2 relative to camera 1.
        n_points: correspondences kept per scene (sampled on the visible planes).
        min_points: scenes with fewer visible correspondences are drawn again.
        seed: seed of the scene pools (independent of the training seed).
        crop: crop of training items, ``random`` or ``center``.
    """

    train_scenes: int = 600
    val_scenes: int = 64
    test_scenes: int = 64
    n_planes: tuple[int, int] = (3, 4)
    focal_px: tuple[float, float] = (180.0, 320.0)
    principal_jitter_px: float = 8.0
    depth: tuple[float, float] = (3.0, 8.0)
    background_depth: tuple[float, float] = (10.0, 14.0)
    plane_size: tuple[float, float] = (0.25, 0.55)
    max_tilt_deg: float = 40.0
    baseline: tuple[float, float] = (0.4, 1.2)
    max_rotation_deg: float = 8.0
    n_points: int = 512
    min_points: int = 32
    seed: int = 0
    crop: str = "random"

    @classmethod
    def from_dict(cls, overrides) -> PlanarSceneConfig:
        overrides = dict(overrides or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(f"data.scene: unknown keys {unknown}; expected some of {sorted(known)}")
        # Ranges arrive as lists (YAML) or ListConfigs (a command-line override read through the config).
        cfg = cls(**{k: tuple(v) if isinstance(v, Sequence) and not isinstance(v, str) else v
                     for k, v in overrides.items()})
        if cfg.crop not in ("random", "center"):
            raise ConfigError(f"data.scene.crop={cfg.crop!r}: expected 'random' or 'center'")
        if not 2 <= cfg.n_planes[0] <= cfg.n_planes[1]:
            raise ConfigError(f"data.scene.n_planes={list(cfg.n_planes)}: expected [min, max] with 2 <= min <= max")
        if cfg.depth[1] >= cfg.background_depth[0]:
            raise ConfigError(
                f"data.scene: foreground depths {list(cfg.depth)} must lie in front of the background "
                f"{list(cfg.background_depth)}"
            )
        return cfg

    def pool_size(self, stage: str) -> int:
        return {"train": self.train_scenes, "val": self.val_scenes, "test": self.test_scenes}[stage]

    def key(self) -> str:
        """Hash of the parameters that change the rendered views."""
        params = {k: v for k, v in asdict(self).items() if k not in ("crop", "train_scenes", "val_scenes", "test_scenes")}
        return hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:12]


@dataclass(frozen=True, eq=False)
class Plane:
    """A textured rectangle, world (camera-1) coordinates.

    Attributes:
        B: ``(3, 3)`` texture pixel (s, r, 1) -> world point, X = B @ (s, r, 1) (pixel centres at integers).
        normal: ``(3,)`` unit normal; the plane is normal · X = offset.
        offset: scalar.
        texture_wh: (tw, th) texture size in pixels.
        photo: index of the stage photo the texture is cut from; crop: (x0, y0, w, h) in that photo.
    """

    B: np.ndarray
    normal: np.ndarray
    offset: float
    texture_wh: tuple[int, int]
    photo: int
    crop: tuple[int, int, int, int]


@dataclass(frozen=True, eq=False)
class PlanarScene:
    """Two cameras and the planes they see. ``K`` ``(3, 3)`` px; X2 = R X1 + t; planes back to front."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    planes: tuple[Plane, ...]
    point_seed: int

    def camera(self, view: int) -> tuple[np.ndarray, np.ndarray]:
        """World-to-camera ``(R, t)`` of view 0 (camera 1) or 1 (camera 2)."""
        return (np.eye(3), np.zeros(3)) if view == 0 else (self.R, self.t)

    def fundamental(self) -> np.ndarray:
        """``(3, 3)`` float64 F in pixels of the rendered views, x2ᵀ F x1 = 0."""
        K, R, t = (torch.from_numpy(a) for a in (self.K, self.R, self.t))
        return fundamental_from_pose(K, K, R, t).numpy()


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``angle_rad`` about a unit ``axis`` (Rodrigues)."""
    return cv2.Rodrigues((np.asarray(axis, np.float64) * angle_rad).reshape(3, 1))[0]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    return _unit(rng.normal(size=3))


def _plane_frame(rng: np.random.Generator, max_tilt_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normal facing camera 1 within ``max_tilt_deg`` of its axis, and two in-plane axes (u right-ish, v down-ish)."""
    tilt = np.deg2rad(max_tilt_deg) * np.sqrt(rng.uniform())
    azimuth = rng.uniform(0, 2 * np.pi)
    n = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])
    spin = rng.uniform(-np.pi / 6, np.pi / 6)
    u = rotation_about(n, spin) @ _unit(np.cross(n, [0.0, 1.0, 0.0]))
    return n, u, np.cross(u, n)


def _texture_corners(wh: tuple[int, int]) -> np.ndarray:
    """``(4, 3)`` homogeneous texture pixels of the corners of a ``wh`` texture (its outer pixel edges)."""
    tw, th = wh
    return np.array([[-0.5, -0.5, 1], [tw - 0.5, -0.5, 1], [tw - 0.5, th - 0.5, 1], [-0.5, th - 0.5, 1]])


def _corners(B: np.ndarray, wh: tuple[int, int]) -> np.ndarray:
    """``(4, 3)`` world corners of a texture rectangle."""
    return _texture_corners(wh) @ B.T


def _make_plane(
    rng: np.random.Generator,
    center: np.ndarray,
    half_wh: tuple[float, float],
    frame: tuple[np.ndarray, np.ndarray, np.ndarray],
    f: float,
    photo_shapes: list[tuple[int, int]],
) -> Plane:
    n, u, v = frame
    a, b = half_wh
    depth = max(center[2], 1e-3)
    # Textures about as many pixels as the plane covers in the view: little aliasing, little wasted work.
    tw = int(np.clip(round(2 * a * f / depth), 16, 768))
    th = int(np.clip(round(2 * b * f / depth), 16, 768))
    corner = center - a * u - b * v
    B = np.stack([2 * a / tw * u, 2 * b / th * v, corner + a / tw * u + b / th * v], axis=1)
    photo = int(rng.integers(len(photo_shapes)))
    H, W = photo_shapes[photo]
    aspect = tw / th
    scale = rng.uniform(0.35, 1.0)
    cw = max(8, int(scale * min(W, H * aspect)))
    ch = max(8, int(cw / aspect))
    x0 = int(rng.integers(0, max(1, W - cw + 1)))
    y0 = int(rng.integers(0, max(1, H - ch + 1)))
    return Plane(B, n, float(n @ center), (tw, th), photo, (x0, y0, min(cw, W), min(ch, H)))


def sample_scene(
    cfg: PlanarSceneConfig, photo_shapes: list[tuple[int, int]], rng: np.random.Generator, size: int
) -> PlanarScene:
    """Draw a scene whose planes lie in front of both cameras (cheap: no pixel work).

    Args:
        cfg: scene parameters.
        photo_shapes: ``(H, W)`` of each photo of the stage.
        rng: the scene's generator.
        size: side of the rendered views in pixels.
    """
    half = size / 2.0
    for _ in range(100):
        f = rng.uniform(*cfg.focal_px)
        cx, cy = (half - 0.5) + rng.uniform(-cfg.principal_jitter_px, cfg.principal_jitter_px, size=2)
        K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        R = rotation_about(_random_unit(rng), np.deg2rad(rng.uniform(0, cfg.max_rotation_deg)))
        C2 = _random_unit(rng) * rng.uniform(*cfg.baseline)
        t = -R @ C2

        zb = rng.uniform(*cfg.background_depth)
        # A background nearly facing the camera stays far from both cameras, so a finite rectangle fills the views.
        frame = _plane_frame(rng, min(cfg.max_tilt_deg, 15.0))
        # Large enough to fill both views: the view's half-width at that depth, plus the baseline, with margin.
        extent = 1.6 * (zb * half / f + np.linalg.norm(C2))
        planes = [_make_plane(rng, np.array([0.0, 0.0, zb]), (extent, extent), frame, f, photo_shapes)]
        n_fore = int(rng.integers(cfg.n_planes[0], cfg.n_planes[1] + 1)) - 1
        for z in np.sort(rng.uniform(*cfg.depth, size=n_fore))[::-1]:
            px = rng.uniform(0.15 * size, 0.85 * size, size=2)
            center = np.array([(px[0] - cx) / f, (px[1] - cy) / f, 1.0]) * z
            w_half = rng.uniform(*cfg.plane_size) * z * half / f
            half_wh = (w_half, w_half * rng.uniform(0.6, 1.4))
            planes.append(_make_plane(rng, center, half_wh, _plane_frame(rng, cfg.max_tilt_deg), f, photo_shapes))
        corners = np.concatenate([_corners(p.B, p.texture_wh) for p in planes])
        if corners[:, 2].min() > 0.5 and (corners @ R.T + t)[:, 2].min() > 0.5:
            return PlanarScene(K, R, t, tuple(planes), int(rng.integers(2**31)))
    raise ConfigError("could not draw a planar scene in front of both cameras; check data.scene ranges")


def plane_homography(scene: PlanarScene, plane: Plane, view: int) -> np.ndarray:
    """``(3, 3)`` texture pixel -> view pixel homography, K (R B + t e3ᵀ)."""
    R, t = scene.camera(view)
    M = R @ plane.B
    M[:, 2] += t
    return scene.K @ M


def inverse_depth_coeffs(scene: PlanarScene, plane: Plane, view: int) -> np.ndarray:
    """``(3,)`` c with 1 / depth = c · (x, y, 1) at view pixel (x, y) on the plane (inverse depth is affine in pixels)."""
    R, t = scene.camera(view)
    n = R @ plane.normal
    return np.linalg.inv(scene.K).T @ n / (plane.offset + n @ t)


def _inside_rectangle(scene: PlanarScene, plane: Plane, view: int, pix: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: the rays of homogeneous pixels ``pix`` ``(N, 3)`` hit the plane's rectangle in front of the camera."""
    st = pix @ np.linalg.inv(plane_homography(scene, plane, view)).T
    with np.errstate(divide="ignore", invalid="ignore"):
        s, r = st[:, 0] / st[:, 2], st[:, 1] / st[:, 2]
    tw, th = plane.texture_wh
    front = pix @ inverse_depth_coeffs(scene, plane, view) > 0
    return front & (s >= -0.5) & (s <= tw - 0.5) & (r >= -0.5) & (r <= th - 0.5)


def label_map(scene: PlanarScene, view: int, size: int) -> np.ndarray:
    """``(size, size)`` int: index of the nearest plane seen at each pixel (-1 where none), the z-buffer."""
    xs = np.arange(size, dtype=np.float32)
    best = np.full((size, size), -np.inf, dtype=np.float32)
    label = np.full((size, size), -1, dtype=np.int64)
    mask = np.empty((size, size), dtype=np.uint8)
    for j, plane in enumerate(scene.planes):
        # Every corner is in front of both cameras (sample_scene), so the rectangle projects to a convex quad.
        quad = _texture_corners(plane.texture_wh) @ plane_homography(scene, plane, view).T
        quad = quad[:, :2] / quad[:, 2:]
        mask[:] = 0
        cv2.fillConvexPoly(mask, np.round(quad * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
        a, b, c = inverse_depth_coeffs(scene, plane, view).astype(np.float32)
        inv_depth = a * xs[None, :] + (b * xs[:, None] + c)
        front = (mask > 0) & (inv_depth > best)
        best[front], label[front] = inv_depth[front], j
    return label


def render_views(scene: PlanarScene, size: int, photos: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Both ``(size, size, 3)`` uint8 views: every plane warped by its homography and z-buffered.

    Textures are cut and resized once for the two views (the area filter is most of the cost).
    """
    textures = [resize(photos[p.photo][p.crop[1] : p.crop[1] + p.crop[3], p.crop[0] : p.crop[0] + p.crop[2]],
                       p.texture_wh) for p in scene.planes]
    views = []
    for view in (0, 1):
        label = label_map(scene, view, size)
        out = np.zeros((size, size, 3), dtype=np.uint8)
        for j, (plane, texture) in enumerate(zip(scene.planes, textures, strict=True)):
            mask = (label == j).astype(np.uint8)
            if not mask.any():
                continue
            warped = cv2.warpPerspective(
                texture, plane_homography(scene, plane, view), (size, size), flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            cv2.copyTo(warped, mask, out)
        views.append(out)
    return views[0], views[1]


class _Calls(Dataset):
    """``fn(args[k])`` as item ``k`` (the work of :func:`ordered_map`'s loader workers)."""

    def __init__(self, fn: Callable, args: Sequence) -> None:
        self.fn, self.args = fn, args

    def __len__(self) -> int:
        return len(self.args)

    def __getitem__(self, k: int):
        return self.fn(self.args[k])


def _one(item):
    return item


def parallel_workers(n: int) -> int:
    """Processes that draw or render ``n`` scenes: every CPU of the job, none for a few scenes (a worker's start
    costs more than it saves)."""
    return available_cpus() if n >= PARALLEL_FROM and available_cpus() > 1 else 0


def ordered_map(fn: Callable, args: Sequence, what: str, workers: int | None = None) -> Iterator:
    """``fn(a)`` for each of ``args`` in order, computed by ``workers`` loader processes
    (:func:`parallel_workers` if ``None``; 0: here), with :func:`~geo_transfer.progress.progress` shown."""
    workers = parallel_workers(len(args)) if workers is None else workers
    calls = _Calls(fn, args)
    if workers == 0:
        results = map(calls.__getitem__, range(len(args)))
    else:
        results = iter(DataLoader(calls, batch_size=None, num_workers=workers, collate_fn=_one,
                                  prefetch_factor=4))
    yield from progress(results, len(args), what, "scenes", log)


class ViewStream:
    """Image loaders of the two views of each scene, rendered in order by :func:`ordered_map` on the first call:
    ``loader(k, view)`` for k = 0, 1, ... and view 0 then 1, the order in which
    :func:`~geo_transfer.data.pairs.images.build_image_array` asks for them (nothing is rendered if the views are
    in the image cache)."""

    def __init__(self, scenes: Sequence[PlanarScene], size: int, photos: list[np.ndarray], what: str) -> None:
        self.render = partial(render_views, size=size, photos=photos)
        self.scenes, self.what = scenes, what
        self.stream: Iterator | None = None
        self.k, self.views = -1, None

    def __call__(self, k: int, view: int) -> np.ndarray:
        if self.stream is None:
            self.stream = ordered_map(self.render, self.scenes, self.what)
        if view == 0:
            self.k, self.views = self.k + 1, next(self.stream)
        if k != self.k:
            raise RuntimeError(f"scene {k} view {view} asked for out of order (at scene {self.k})")
        out = self.views[view]
        if view == 1:
            self.views = None
        return out


def scene_points(scene: PlanarScene, size: int, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Correspondences of a scene: points on the planes visible in view 1, kept where visible in view 2.

    Returns:
        pts1, pts2: ``(N, 2)`` float32 pixels of the rendered views (N <= ``n_points``), exact by construction.
    """
    rng = np.random.default_rng(scene.point_seed)
    xy = rng.uniform(-0.5, size - 0.5, size=(4 * n_points, 2))
    pix1 = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    labels = [label_map(scene, v, size) for v in (0, 1)]
    near = lambda p: np.clip(np.rint(p).astype(np.int64), 0, size - 1)  # noqa: E731
    j1 = labels[0][near(xy[:, 1]), near(xy[:, 0])]
    pts1, pts2 = [], []
    for j, plane in enumerate(scene.planes):
        sel = j1 == j
        if not sel.any():
            continue
        inside = _inside_rectangle(scene, plane, 0, pix1[sel])
        inv_depth = pix1[sel] @ inverse_depth_coeffs(scene, plane, 0)
        X = (pix1[sel] @ np.linalg.inv(scene.K).T) / inv_depth[:, None]
        x2 = (X @ scene.R.T + scene.t) @ scene.K.T
        p2 = x2[:, :2] / x2[:, 2:]
        ok = inside & (x2[:, 2] > 0) & (p2 >= -0.5).all(axis=1) & (p2 <= size - 0.5).all(axis=1)
        ok[ok] &= labels[1][near(p2[ok, 1]), near(p2[ok, 0])] == j
        pts1.append(xy[sel][ok])
        pts2.append(p2[ok])
    pts1, pts2 = np.concatenate(pts1), np.concatenate(pts2)
    # Back in the random order of the samples, so the first n_points spread over all planes.
    order = rng.permutation(len(pts1))[:n_points]
    return pts1[order].astype(np.float32), pts2[order].astype(np.float32)


def scene_rng(seed: int, stage: str, index: int) -> np.random.Generator:
    """The generator of scene ``index`` of ``stage``'s pool."""
    return np.random.default_rng([seed, STAGES.index(stage), index])


def draw_scene(cfg: PlanarSceneConfig, shapes: list[tuple[int, int]], stage: str, size: int, i: int
               ) -> tuple[PlanarScene, tuple[np.ndarray, np.ndarray]]:
    """Scene ``i`` of a stage's pool with its correspondences (redrawn while too few are visible)."""
    rng = scene_rng(cfg.seed, stage, int(i))
    for _ in range(20):
        scene = sample_scene(cfg, shapes, rng, size)
        pts = scene_points(scene, size, cfg.n_points)
        if len(pts[0]) >= cfg.min_points:
            return scene, pts
    raise ConfigError(f"planar scene {stage}/{i}: fewer than {cfg.min_points} visible points in 20 draws")


def stage_scenes(
    cfg: PlanarSceneConfig, photos: list[np.ndarray], stage: str, indices: np.ndarray, size: int,
    workers: int | None = None,
) -> tuple[list[PlanarScene], list[tuple[np.ndarray, np.ndarray]]]:
    """The scenes ``indices`` of a stage's pool with their correspondences, drawn by ``workers`` processes
    (:func:`ordered_map`)."""
    draw = partial(draw_scene, cfg, [p.shape[:2] for p in photos], stage, size)
    drawn = list(ordered_map(draw, [int(i) for i in indices], f"planar {stage} scenes", workers))
    return [d[0] for d in drawn], [d[1] for d in drawn]

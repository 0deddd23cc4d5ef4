"""Write a complete nerfstudio-data scene with exact ground truth (`sugar2d-synth`).

Layout of OUT:
  transforms.json          OpenCV pinhole intrinsics, camera-to-world in nerfstudio's (OpenGL) axes
  images/frame_XXXXX.png   rendered photos: exact ray casting (Lambertian, view-independent), or
                           `--renderer pathtrace` (synth/pathtrace.py: Mitsuba 3, rough-specular
                           object on a textured ground under sky and sun, render + sensor noise)
  masks/frame_XXXXX.png    object masks (255 = object), referenced by each frame's mask_path
                           (`--masks referenced`; `written`, the default of pathtraced scenes, keeps
                           them for evaluation only: the method sees no mask, as with photos)
  sparse_pc.ply            SfM-like sparse points with colours (ply_file_path)
  gt_mesh.ply              the ground-truth object surface seen by at least one camera (as DTU's
                           observation mask restricts its GT), in the same world frame
  gt/depth/frame_XXXXX.npy exact z-depth [H,W] float32 of the object and the ground (0 = sky)
  gt/normal/frame_XXXXX.npy exact world normals [H,W,3] float32, facing the camera
  priors/{depth,normal}/     only with --priors gt|degraded|realistic: prior maps made from the GT
                           (synth/priors.py; `realistic` also keeps the unaligned network-like maps
                           in priors_raw/ and aligns them with the import path of sugar2d-priors)
With `--poses sfm` (needs `--sfm pycolmap`) the frames carry pycolmap's cameras, mapped into the GT
frame by the similarity of their centres, and only the registered views; each frame keeps its true
pose as `gt_transform_matrix` for evaluation. `sugar2d_synth.ground` (height, half size) and
`object_bbox` give the evaluation its object crop and ground-flatness region.
The ground-truth maps are for testing the prior pipeline; nothing uses them as priors by default.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Literal

import numpy as np
import open3d as o3d
from PIL import Image

from sugar2d_method.data.process_data import run_sfm, sparse_points, write_points_ply
from sugar2d_method.eval.alignment import apply_sim3, umeyama
from sugar2d_method.frames import FLIP_YZ

from .cameras import hemisphere_cameras
from .meshes import load_gt_mesh
from .pathtrace import PathTracedRenderer, PathTraceSettings
from .priors import write_synth_priors
from .render import PLANE_HALF, SceneRenderer, ground_plane

TEXTURES = ("astronaut", "coffee", "chelsea", "rocket")
PLANE_TEXTURE = "gravel"


@dataclass
class SynthConfig:
    """What `sugar2d-synth` renders."""

    mesh: str = "bunny"  # bundled mesh name or a mesh file path
    views: int = 48  # number of cameras on the frontal cap (DTU has 49 or 64)
    width: int = 320
    height: int = 240
    texture: str = "astronaut"  # scikit-image photo used as the object texture
    seed: int = 0
    renderer: Literal["raycast", "pathtrace"] = "raycast"  # exact Lambertian ray casting, or Mitsuba 3 path tracing
    background: Literal["auto", "none", "plane"] = "auto"  # "plane": a gravel-textured ground (auto: with pathtrace)
    ground_tiles: float = 1.0  # the ground photo repeats this many times per side (> 1: a repeating texture)
    masks: Literal["auto", "referenced", "written"] = "auto"  # mask_path in transforms.json (auto: not with pathtrace)
    spp: int = 32  # pathtrace: samples per pixel (render noise)
    sensor_noise: float = 0.01  # pathtrace: shot-noise std at white (read noise half of it)
    specular: float = 0.5  # pathtrace: the object's specular amount (0 = diffuse, no highlights)
    camera_distance: float = 3.0  # in object radii (the object is scaled to radius 1)
    azimuth_deg: float = 75.0  # cameras within ±this azimuth of the front
    elevation_min_deg: float = 5.0  # camera elevations above the ground (DTU-like frontal sector)
    elevation_max_deg: float = 60.0
    fov_deg: float = 45.0  # horizontal field of view
    sparse_points_per_view: int = 150  # SfM-like points sampled per view on the visible surface
    sparse_noise: float = 0.003  # Gaussian noise of the sparse points (object radii)
    sparse_outlier_fraction: float = 0.02  # uniform outliers in the scene box
    priors: Literal["none", "gt", "degraded", "realistic"] = "none"  # write priors/ from the GT maps (synth/priors.py)
    sfm: Literal["synthetic", "pycolmap"] = "synthetic"  # sparse_pc.ply: noisy GT samples, or real pycolmap SfM
    poses: Literal["exact", "sfm"] = "exact"  # cameras of transforms.json: the true ones, or pycolmap's (--sfm pycolmap)


def photo(name: str) -> np.ndarray:
    """A real photo shipped with scikit-image, as float RGB in [0,1]."""
    import skimage.data

    if not hasattr(skimage.data, name):
        raise ValueError(f"--texture: unknown scikit-image photo {name!r}; try one of {', '.join(TEXTURES)}")
    img = np.asarray(getattr(skimage.data, name)(), dtype=np.float64) / 255.0
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img[..., :3]


def intrinsics(cfg: SynthConfig) -> np.ndarray:
    f = 0.5 * cfg.width / np.tan(np.radians(cfg.fov_deg) / 2)
    return np.array([[f, 0, cfg.width / 2], [0, f, cfg.height / 2], [0, 0, 1.0]])


def _sparse_points(views: list, c2ws: np.ndarray, K: np.ndarray, cfg: SynthConfig, rng: np.random.Generator):
    """Points on the visible surface as SfM would give them: back-projected GT depth at random
    hit pixels, Gaussian noise, a fraction of uniform outliers; colours from the photos."""
    pts, cols = [], []
    for view, c2w in zip(views, c2ws):
        rows, cols_idx = np.nonzero(view.depth > 0)
        if len(rows) == 0:
            continue
        pick = rng.choice(len(rows), size=min(cfg.sparse_points_per_view, len(rows)), replace=False)
        r, c = rows[pick], cols_idx[pick]
        z = view.depth[r, c].astype(np.float64)
        cam = np.stack([(c + 0.5 - K[0, 2]) / K[0, 0] * z, (r + 0.5 - K[1, 2]) / K[1, 1] * z, z], -1)
        pts.append(cam @ c2w[:3, :3].T + c2w[:3, 3])
        cols.append(view.rgb[r, c])
    pts = np.concatenate(pts) + rng.normal(scale=cfg.sparse_noise, size=(sum(len(p) for p in pts), 3))
    cols = np.concatenate(cols)
    n_out = int(round(cfg.sparse_outlier_fraction * len(pts)))
    outliers = rng.uniform(-1.5, 1.5, size=(n_out, 3))
    return np.concatenate([pts, outliers]), np.concatenate([cols, rng.integers(0, 256, size=(n_out, 3), dtype=np.uint8)])


def _pycolmap_points(image_dir: Path, c2ws: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict, dict]:
    """Real SfM on the rendered images (pycolmap, CPU), mapped into the GT frame by the similarity
    that best aligns the reconstructed camera centres with the true ones. Also returns, per
    registered image name, its camera in the GT frame: OpenCV c2w [4,4] and SIMPLE_RADIAL (f, cx, cy, k)."""
    names = sorted(p.name for p in image_dir.iterdir())
    with tempfile.TemporaryDirectory(prefix="sugar2d-sfm-") as work:
        result = run_sfm(image_dir, names, Path(work), log=lambda _: None)
        rec = result.reconstruction
        if len(result.registered) < 3:
            raise ValueError(f"--sfm pycolmap: only {len(result.registered)} views registered; try --background plane")
        images = [rec.images[i] for i in rec.reg_image_ids()]
        est = np.array([im.projection_center() for im in images])
        true = np.array([c2ws[names.index(im.name), :3, 3] for im in images])
        s, R, t = umeyama(est, true)
        residual = np.linalg.norm(apply_sim3(s, R, t, est) - true, axis=1)
        cameras = {}
        for im in images:
            w2c = np.eye(4)
            w2c[:3] = im.cam_from_world().matrix()
            c2w = np.linalg.inv(w2c)
            c2w[:3, :3] = R @ c2w[:3, :3]
            c2w[:3, 3] = apply_sim3(s, R, t, c2w[None, :3, 3])[0]
            cameras[im.name] = (c2w, np.asarray(rec.cameras[im.camera_id].params, dtype=np.float64))
        xyz, rgb = sparse_points(rec)
        info = {"registered": len(result.registered), "views": len(names), "points": int(len(xyz)),
                "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
                "camera_center_error_mean": float(residual.mean()), "camera_center_error_max": float(residual.max()),
                "seconds": {k: round(v, 2) for k, v in result.seconds.items()}}
    return apply_sim3(s, R, t, xyz), rgb, info, cameras


def _sfm_frames(frames: list, cameras: dict) -> list:
    """The registered frames with pycolmap's cameras (GT frame) and their true poses kept aside."""
    out = []
    for frame in frames:
        name = Path(frame["file_path"]).name
        if name not in cameras:
            continue
        c2w, (f, cx, cy, k) = cameras[name]
        out.append({**frame, "transform_matrix": (c2w @ FLIP_YZ).tolist(), "gt_transform_matrix": frame["transform_matrix"],
                    "fl_x": f, "fl_y": f, "cx": cx, "cy": cy, "k1": k})
    return out


def _resolve(cfg: SynthConfig) -> SynthConfig:
    """The config with its "auto" choices made (what the scene's metadata records)."""
    traced = cfg.renderer == "pathtrace"
    return replace(cfg, background=("plane" if traced else "none") if cfg.background == "auto" else cfg.background,
                   masks=("written" if traced else "referenced") if cfg.masks == "auto" else cfg.masks)


def write_scene(out: Path, cfg: SynthConfig) -> dict:
    """Render and write the scene to `out` (must not exist or be empty), atomically: everything is
    written to a temporary folder beside it and renamed at the end. Returns a short summary."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"OUT: {out} exists and is not an empty folder; choose a new folder")
    if cfg.views < 3:
        raise ValueError(f"--views: expected at least 3 views, got {cfg.views}")
    if cfg.width < 8 or cfg.height < 8:
        raise ValueError(f"--width/--height: expected at least 8 px, got {cfg.width}x{cfg.height}")
    if cfg.poses == "sfm" and cfg.sfm != "pycolmap":
        raise ValueError("--poses sfm: the cameras come from SfM, so it needs --sfm pycolmap")
    if cfg.spp < 1 or cfg.sensor_noise < 0 or cfg.ground_tiles <= 0:
        raise ValueError(f"--spp {cfg.spp} / --sensor-noise {cfg.sensor_noise} / --ground-tiles {cfg.ground_tiles}: "
                         "expected spp >= 1, noise >= 0, tiles > 0")
    if not 0 <= cfg.specular <= 1:
        raise ValueError(f"--specular: expected the object's specular amount in [0, 1], got {cfg.specular}")
    cfg = _resolve(cfg)
    mesh = load_gt_mesh(cfg.mesh)
    texture = photo(cfg.texture)
    ground = photo(PLANE_TEXTURE) if cfg.background == "plane" else None
    if cfg.renderer == "pathtrace":
        settings = PathTraceSettings(spp=cfg.spp, sensor_noise=cfg.sensor_noise, ground_tiles=cfg.ground_tiles,
                                     object_specular=cfg.specular)
        traced = PathTracedRenderer(mesh, texture, ground, settings, cfg.seed)
        render = traced.render
    else:
        renderer = SceneRenderer(mesh, texture, ground, cfg.ground_tiles)
        render = lambda i, c2w, K, w, h: renderer.render(c2w, K, w, h)  # noqa: E731
    rng = np.random.default_rng(cfg.seed)
    c2ws = hemisphere_cameras(cfg.views, cfg.camera_distance, cfg.azimuth_deg, (cfg.elevation_min_deg, cfg.elevation_max_deg), rng)
    K = intrinsics(cfg)

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for sub in ("images", "masks", "gt/depth", "gt/normal"):
            (tmp / sub).mkdir(parents=True)
        views, frames = [], []
        for i, c2w in enumerate(c2ws):
            view = render(i, c2w, K, cfg.width, cfg.height)
            views.append(view)
            name = f"frame_{i:05d}"
            Image.fromarray(view.rgb).save(tmp / "images" / f"{name}.png")
            Image.fromarray(view.mask.astype(np.uint8) * 255).save(tmp / "masks" / f"{name}.png")
            np.save(tmp / "gt" / "depth" / f"{name}.npy", view.depth)
            np.save(tmp / "gt" / "normal" / f"{name}.npy", view.normal)
            frame = {"file_path": f"images/{name}.png", "transform_matrix": (c2w @ FLIP_YZ).tolist()}
            if cfg.masks == "referenced":
                frame["mask_path"] = f"masks/{name}.png"
            frames.append(frame)
        sfm_info = None
        if cfg.sfm == "pycolmap":
            xyz, rgb, sfm_info, sfm_cameras = _pycolmap_points(tmp / "images", c2ws)
            if cfg.poses == "sfm":
                frames = _sfm_frames(frames, sfm_cameras)
        else:
            xyz, rgb = _sparse_points(views, c2ws, K, cfg, rng)
        write_points_ply(tmp / "sparse_pc.ply", xyz, rgb)
        if cfg.priors != "none":
            write_synth_priors(tmp, views, c2ws, K, cfg.priors, cfg.seed)
        seen = np.unique(np.concatenate([v.seen_faces for v in views]))
        gt = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces[seen]))
        gt.remove_unreferenced_vertices()
        if not o3d.io.write_triangle_mesh(str(tmp / "gt_mesh.ply"), gt):
            raise OSError(f"cannot write {tmp / 'gt_mesh.ply'}")
        extra = {"object_bbox": [mesh.vertices.min(0).tolist(), mesh.vertices.max(0).tolist()]}
        if ground is not None:
            extra["ground"] = {"y": ground_plane(mesh)[2], "half_size": PLANE_HALF, "up": [0.0, 1.0, 0.0]}
        meta = {
            "camera_model": "OPENCV", "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
            "w": cfg.width, "h": cfg.height, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
            "ply_file_path": "sparse_pc.ply", "frames": frames,
            "sugar2d_synth": {**{f.name: getattr(cfg, f.name) for f in fields(SynthConfig)}, "gt_mesh": "gt_mesh.ply", "gt_depth_dir": "gt/depth", "gt_normal_dir": "gt/normal",
                              "mesh_source": Path(mesh.source).name, **extra, **({"sfm_result": sfm_info} if sfm_info else {})},
        }
        (tmp / "transforms.json").write_text(json.dumps(meta, indent=2))
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    coverage = float(np.mean([v.mask.mean() for v in views]))
    return {"views": len(views), "sparse_points": len(xyz), "mean_mask_coverage": coverage,
            "seen_faces": len(seen), "faces": len(mesh.faces)}

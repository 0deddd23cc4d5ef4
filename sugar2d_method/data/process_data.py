"""Photos → nerfstudio-data scene with pycolmap on the CPU (`sugar2d-process-data`).

SIFT extraction, exhaustive or sequential matching, incremental mapping; the reconstruction with
the most registered images is kept and undistorted to PINHOLE cameras (pycolmap's undistorter, also
applied to the masks); the scene gets `transforms.json` (per-frame intrinsics when the images have
different cameras), `images/`, optional `masks/` (255 = keep, as nerfstudio expects) and
`sparse_pc.ply` with colours. Everything is written to a temporary folder and renamed at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Literal, Optional

import numpy as np
import open3d as o3d
from PIL import Image

from sugar2d_method.data.sfm_checks import camera_stats, suspect_cameras
from sugar2d_method.frames import FLIP_YZ

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


@dataclass
class SfMResult:
    """A reconstruction and the bookkeeping around it."""

    reconstruction: object  # pycolmap.Reconstruction (the largest)
    images: List[str]  # all input image names
    registered: List[str]  # names registered in the kept reconstruction
    seconds: Dict[str, float]  # per step wall time

    @property
    def unregistered(self) -> List[str]:
        reg = set(self.registered)
        return [n for n in self.images if n not in reg]


def list_images(folder: Path) -> List[str]:
    """Image file names in `folder` (sorted), each checked to be a readable image."""
    if not Path(folder).is_dir():
        raise ValueError(f"--images: {folder} is not a folder")
    names = sorted(p.name for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if len(names) < 3:
        raise ValueError(f"--images: {folder} has {len(names)} image(s); structure from motion needs at least 3")
    bad = []
    for name in names:
        try:
            with Image.open(Path(folder) / name) as im:
                im.verify()
        except Exception as exc:  # PIL raises many types for broken files
            bad.append(f"{name} ({type(exc).__name__})")
    if bad:
        raise ValueError(f"--images: unreadable image(s): {', '.join(bad[:10])}")
    return names


def _downscaled(src: Path, dst: Path, names: List[str], factor: int, masks: bool = False) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for name in names:
        with Image.open(src / name) as im:
            size = (max(1, im.width // factor), max(1, im.height // factor))
            im.resize(size, Image.NEAREST if masks else Image.LANCZOS).save(dst / name)


def run_sfm(image_dir: Path, names: List[str], work: Path, matcher: Literal["exhaustive", "sequential"] = "exhaustive",
            single_camera: bool = True, log: Callable[[str], None] = print) -> SfMResult:
    """Extract, match and map `names` in `image_dir` with pycolmap; keep the largest reconstruction."""
    import pycolmap

    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    seconds = {}
    t0 = time.time()
    mode = pycolmap.CameraMode.SINGLE if single_camera else pycolmap.CameraMode.PER_IMAGE
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=mode, reader_options=reader,
                              device=pycolmap.Device.cpu)
    seconds["extract"] = time.time() - t0
    log(f"[1/3] SIFT features of {len(names)} images ({seconds['extract']:.1f} s)")
    t0 = time.time()
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
    elif matcher == "sequential":
        pycolmap.match_sequential(db, device=pycolmap.Device.cpu)
    else:
        raise ValueError(f"--matcher: expected exhaustive or sequential, got {matcher!r}")
    seconds["match"] = time.time() - t0
    log(f"[2/3] {matcher} matching ({seconds['match']:.1f} s)")
    t0 = time.time()
    (work / "sparse").mkdir(exist_ok=True)
    recs = pycolmap.incremental_mapping(db, image_dir, work / "sparse")
    seconds["map"] = time.time() - t0
    if not recs:
        raise ValueError(f"--images: no initial image pair found; pycolmap could not start a reconstruction from "
                         f"{len(names)} images (too little texture or overlap?)")
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    registered = sorted(rec.images[i].name for i in rec.reg_image_ids())
    log(f"[3/3] incremental mapping: {len(recs)} model(s), largest has {len(registered)}/{len(names)} images "
        f"({seconds['map']:.1f} s)")
    return SfMResult(rec, names, registered, seconds)


def undistort(result: SfMResult, image_dir: Path, out: Path, names: Optional[List[str]] = None):
    """pycolmap's undistortion of the kept reconstruction's images to PINHOLE; returns the
    undistorted pycolmap.Reconstruction (images in out/images)."""
    import pycolmap

    model = out.parent / f".{out.name}.model"
    model.mkdir(parents=True, exist_ok=True)
    result.reconstruction.write(model)
    pycolmap.undistort_images(out, model, image_dir, image_names=names or result.registered)
    shutil.rmtree(model, ignore_errors=True)
    return pycolmap.Reconstruction(out / "sparse")


def camera_entry(camera) -> dict:
    """transforms.json intrinsics of a PINHOLE pycolmap camera."""
    fx, fy, cx, cy = camera.params[:4]
    return {"fl_x": float(fx), "fl_y": float(fy), "cx": float(cx), "cy": float(cy), "w": int(camera.width),
            "h": int(camera.height), "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0}


def c2w_opengl(image) -> np.ndarray:
    """nerfstudio camera-to-world (OpenGL axes) of a pycolmap image (pycolmap 4: cam_from_world())."""
    w2c = np.eye(4)
    w2c[:3] = image.cam_from_world().matrix()
    return np.linalg.inv(w2c) @ FLIP_YZ


def sparse_points(rec) -> tuple[np.ndarray, np.ndarray]:
    """Points [M,3] and uint8 colours [M,3] of a reconstruction."""
    pts = list(rec.points3D.values())
    xyz = np.array([p.xyz for p in pts], dtype=np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in pts], dtype=np.uint8).reshape(-1, 3)
    return xyz, rgb


def write_points_ply(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pc.colors = o3d.utility.Vector3dVector(rgb.astype(np.float64) / 255.0)
    if not o3d.io.write_point_cloud(str(path), pc):
        raise OSError(f"cannot write {path}")


def _mask_for(masks: Path, name: str) -> Path:
    for candidate in (masks / name, masks / f"{Path(name).stem}.png"):
        if candidate.is_file():
            return candidate
    raise ValueError(f"--masks: no mask for image {name} in {masks} (expected {name} or {Path(name).stem}.png)")


def process_data(images: Path, output_dir: Path, masks: Optional[Path] = None,
                 matcher: Literal["exhaustive", "sequential"] = "exhaustive", downscale: int = 1,
                 single_camera: bool = True, log: Callable[[str], None] = print) -> dict:
    """The whole `sugar2d-process-data` run; returns the summary it prints."""
    images, output_dir = Path(images), Path(output_dir)
    if output_dir.exists() and (not output_dir.is_dir() or any(output_dir.iterdir())):
        raise ValueError(f"--output-dir: {output_dir} exists and is not an empty folder")
    if downscale < 1:
        raise ValueError(f"--downscale: expected an integer >= 1, got {downscale}")
    names = list_images(images)
    if masks is not None:
        mask_files = {n: _mask_for(Path(masks), n) for n in names}
    output_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{output_dir.name}.", dir=output_dir.parent))
    try:
        src = images
        if downscale > 1:
            src = tmp / "work" / "downscaled"
            _downscaled(images, src, names, downscale)
        result = run_sfm(src, names, tmp / "work", matcher, single_camera, log)
        if len(result.registered) < len(names) / 2:
            log(f"warning: only {len(result.registered)}/{len(names)} images registered; not registered: "
                f"{', '.join(result.unregistered[:20])}")
        elif result.unregistered:
            log(f"note: {len(result.unregistered)} image(s) not registered: {', '.join(result.unregistered[:20])}")
        suspects = suspect_cameras(camera_stats(result.reconstruction))
        for name, reasons in suspects.items():
            log(f"warning: camera {name} looks inconsistent: {'; '.join(reasons)}")
        undist = undistort(result, src, tmp / "scene")
        scene = tmp / "scene"
        if masks is not None:
            staged = tmp / "work" / "masks"
            staged.mkdir(parents=True)
            for n in result.registered:  # masks under the image names, resized like the images
                with Image.open(mask_files[n]) as m:
                    m = m.convert("L")
                    with Image.open(src / n) as im:
                        m = m.resize(im.size, Image.NEAREST)
                    m.convert("RGB").save(staged / n)
            mask_out = tmp / "work" / "masks_undistorted"
            undistort(result, staged, mask_out)
            (scene / "masks").mkdir()
            for n in result.registered:
                m = np.asarray(Image.open(mask_out / "images" / n).convert("L")) >= 128
                Image.fromarray(m.astype(np.uint8) * 255).save(scene / "masks" / f"{Path(n).stem}.png")
        shutil.rmtree(scene / "stereo", ignore_errors=True)
        for extra in ("run-colmap-geometric.sh", "run-colmap-photometric.sh"):
            (scene / extra).unlink(missing_ok=True)
        frames, cams = [], set()
        for image_id in sorted(undist.reg_image_ids()):
            image = undist.images[image_id]
            frame = {"file_path": f"images/{image.name}", "transform_matrix": c2w_opengl(image).tolist(),
                     **camera_entry(undist.cameras[image.camera_id])}
            if masks is not None:
                frame["mask_path"] = f"masks/{Path(image.name).stem}.png"
            cams.add(image.camera_id)
            frames.append(frame)
        xyz, rgb = sparse_points(undist)
        write_points_ply(scene / "sparse_pc.ply", xyz, rgb)
        meta = {"camera_model": "OPENCV", "ply_file_path": "sparse_pc.ply", "frames": frames}
        if len(cams) == 1:  # one shared camera: intrinsics at the top level, as ns-process-data writes
            shared = camera_entry(undist.cameras[next(iter(cams))])
            meta.update(shared)
            for f in frames:
                for k in shared:
                    f.pop(k)
        (scene / "transforms.json").write_text(json.dumps(meta, indent=2))
        summary = {"images": len(names), "registered": len(result.registered), "unregistered": result.unregistered,
                   "points": int(len(xyz)), "mean_reprojection_error_px": float(result.reconstruction.compute_mean_reprojection_error()),
                   "cameras": len(cams), "suspect_cameras": suspects, "seconds": {k: round(v, 2) for k, v in result.seconds.items()}}
        (scene / "sfm_summary.json").write_text(json.dumps(summary, indent=2))
        if output_dir.exists():
            output_dir.rmdir()
        os.replace(scene, output_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary

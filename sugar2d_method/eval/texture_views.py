"""How well a coloured mesh reproduces the photos: render it at a scene's views and compare.

A textured mesh (UVs + image) or a vertex-coloured one is ray cast with Open3D from each camera of
the scene (no GPU): the colour at a pixel centre is the texture's bilinear sample at the hit's UV,
or the barycentric blend of the hit triangle's vertex colours. PSNR is over the pixels the mesh
covers, SSIM over the whole image with the uncovered pixels taken from the photo (so they count
for neither mesh). Views are nerfstudio's held-out split of the scene (`eval`, as ns-eval uses), or
its training views (`train`), or `all`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Literal, Optional

import numpy as np
import open3d as o3d
from PIL import Image

from sugar2d_method.frames import pixel_rays

from .oracle import frame_camera, load_transforms


@dataclass
class ColouredMesh:
    vertices: np.ndarray  # [V,3]
    faces: np.ndarray  # [F,3]
    uvs: Optional[np.ndarray] = None  # [V,2] (textured)
    texture: Optional[np.ndarray] = None  # [H,W,3] float in [0,1], row 0 = v 1
    colors: Optional[np.ndarray] = None  # [V,3] float (vertex-coloured)


def load_coloured_mesh(path: Path) -> ColouredMesh:
    """A textured mesh (OBJ/GLB/PLY with UVs and an image) or a vertex-coloured one; one line otherwise."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--mesh: no such file {path}")
    mesh = trimesh.load(str(path), force="mesh", process=False)
    if len(getattr(mesh, "faces", [])) == 0:
        raise ValueError(f"--mesh: {path} has no triangles")
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.uv is not None:
        material = visual.material
        image = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
        if image is not None:
            tex = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
            return ColouredMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(visual.uv), tex)
    colors = getattr(visual, "vertex_colors", None) if visual.kind == "vertex" else None
    if colors is None or len(colors) != len(mesh.vertices):
        raise ValueError(f"--mesh: {path} has neither a texture (UVs + image) nor vertex colours")
    return ColouredMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), colors=np.asarray(colors)[:, :3] / 255.0)


def raycasting_scene(mesh: ColouredMesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene


def render(mesh: ColouredMesh, K: np.ndarray, c2w: np.ndarray, width: int, height: int,
           scene: Optional[o3d.t.geometry.RaycastingScene] = None) -> tuple[np.ndarray, np.ndarray]:
    """(RGB [H,W,3] in [0,1], covered [H,W] bool) of the mesh from an OpenCV camera (`scene`: the
    mesh's ray-casting scene, built once by the caller for many views)."""
    from sugar2d_method.synth.render import bilinear

    scene = scene or raycasting_scene(mesh)
    hit = scene.cast_rays(o3d.core.Tensor(pixel_rays(K, c2w, height, width)))
    covered = np.isfinite(hit["t_hit"].numpy())
    face = mesh.faces[hit["primitive_ids"].numpy()[covered].astype(np.int64)]
    b = hit["primitive_uvs"].numpy()[covered].astype(np.float64)
    w = np.stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], -1)[..., None]
    out = np.zeros((height, width, 3))
    if mesh.texture is not None:
        out[covered] = bilinear(mesh.texture, (mesh.uvs[face] * w).sum(1))
    else:
        out[covered] = (mesh.colors[face] * w).sum(1)
    return out, covered


def split_frames(meta: dict, scene: Path, split: Literal["eval", "train", "all"]) -> List[dict]:
    """The scene's frames of nerfstudio's split (nerfstudio-data's default fraction split)."""
    from nerfstudio.data.utils.dataparsers_utils import get_train_eval_split_fraction

    frames = meta["frames"]
    if split == "all":
        return frames
    names = [str(scene / f["file_path"]) for f in frames]
    i_train, i_eval = get_train_eval_split_fraction(names, 0.9)
    return [frames[i] for i in (i_eval if split == "eval" else i_train)]


def photo_errors(mesh: ColouredMesh, scene: Path, split: Literal["eval", "train", "all"] = "eval") -> dict:
    """Mean PSNR (covered pixels) and SSIM over the split's views (see the module docstring)."""
    from skimage.metrics import structural_similarity

    meta = load_transforms(scene)
    psnrs, ssims, coverage = [], [], []
    caster = raycasting_scene(mesh)
    for frame in split_frames(meta, Path(scene), split):
        photo = np.asarray(Image.open(Path(scene) / frame["file_path"]).convert("RGB"), dtype=np.float64) / 255.0
        K, c2w = frame_camera(meta, frame)
        rgb, covered = render(mesh, K, c2w, photo.shape[1], photo.shape[0], caster)
        if not covered.any():
            continue
        mse = ((rgb[covered] - photo[covered]) ** 2).mean()
        psnrs.append(-10 * np.log10(max(mse, 1e-10)))
        ssims.append(structural_similarity(np.where(covered[..., None], rgb, photo), photo, channel_axis=2, data_range=1.0))
        coverage.append(covered.mean())
    if not psnrs:
        raise ValueError(f"{scene}: the mesh covers no pixel of the {split} views (is it in the scene's frame?)")
    return {"views": len(psnrs), "psnr": float(np.mean(psnrs)), "ssim": float(np.mean(ssims)),
            "coverage": float(np.mean(coverage)), "faces": int(len(mesh.faces))}


def scene_training_views(scene: Path):
    """(K, w2c, RGB float) of the scene's training split: what a texture is baked from."""
    meta = load_transforms(scene)
    for frame in split_frames(meta, Path(scene), "train"):
        K, c2w = frame_camera(meta, frame)
        photo = np.asarray(Image.open(Path(scene) / frame["file_path"]).convert("RGB"), dtype=np.float64) / 255.0
        yield K, np.linalg.inv(c2w), photo

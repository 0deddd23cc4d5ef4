"""Textured meshes: a UV atlas (xatlas) and a texture baked from the training photos.

- `uv_atlas`: xatlas charts the mesh; vertices on chart seams are split, so the result has its own
  vertex list (`vmap` gives each new vertex's original) and UVs in [0,1] (v up, OBJ/glTF).
- `texel_surface`: every texel centre of a size×size texture is located on the mesh by ray casting
  the atlas laid flat (z = 0) with Open3D: its triangle, 3D point and face normal (no texel = no
  triangle there).
- `bake_texture`: each texel's point is projected into every view and kept where the view sees it
  (its camera depth within `DEPTH_TOLERANCE` of the mesh's ray-cast depth at that pixel, facing the
  camera); views are weighted by cos²(viewing angle) / distance; the colour is the weighted mean of
  the views' bilinear samples, then again over the samples within `OUTLIER` of that mean (specular
  highlights and occlusion errors of one view drop out). Texels no view sees are filled by
  dilation from their neighbours (`DILATE_PX` rings, then the mean colour), so mipmaps show no seams.
- `write_textured`: OBJ + MTL + PNG, or GLB with the texture embedded, or PLY (UVs as vertex
  attributes, PNG beside), each written under temporary names and renamed into place.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence, Tuple

import numpy as np
import open3d as o3d

DEPTH_TOLERANCE = 0.01  # a view sees a texel when its depth is within 1% of the mesh's ray-cast depth there
OUTLIER = 0.12  # second pass: only samples this close (RGB in [0,1], max over channels) to the first mean
DILATE_PX = 16  # rings of dilation into the texels no view sees


@dataclass
class Atlas:
    vertices: np.ndarray  # [V',3] (seam vertices split)
    faces: np.ndarray  # [F,3] into vertices
    uvs: np.ndarray  # [V',2] in [0,1], v up
    vmap: np.ndarray  # [V'] index of each vertex in the input mesh


@dataclass
class TexelSurface:
    face: np.ndarray  # [S,S] triangle id of each texel, -1 = none
    points: np.ndarray  # [S,S,3] surface point (valid where face >= 0)
    normals: np.ndarray  # [S,S,3] face normal


def uv_atlas(vertices: np.ndarray, faces: np.ndarray) -> Atlas:
    """Chart the mesh with xatlas (see the module docstring)."""
    import xatlas

    if len(faces) == 0:
        raise ValueError("texture: the mesh has no triangles")
    vmap, new_faces, uvs = xatlas.parametrize(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
    return Atlas(np.asarray(vertices)[vmap].astype(np.float64), new_faces.astype(np.int64), uvs.astype(np.float64),
                 vmap.astype(np.int64))


def texel_surface(atlas: Atlas, size: int) -> TexelSurface:
    """Locate every texel centre on the mesh (see the module docstring)."""
    flat = np.concatenate([atlas.uvs, np.zeros((len(atlas.uvs), 1))], axis=1).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(flat), o3d.core.Tensor(atlas.faces.astype(np.uint32)))
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, 1.0 - u)  # row 0 of the image is v = 1 (top)
    rays = np.zeros((size, size, 6), np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2], rays[..., 5] = uu, vv, 1.0, -1.0
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    face = np.where(np.isfinite(hit["t_hit"].numpy()), hit["primitive_ids"].numpy().astype(np.int64), -1)
    bary = hit["primitive_uvs"].numpy().astype(np.float64)
    w = np.stack([1 - bary[..., 0] - bary[..., 1], bary[..., 0], bary[..., 1]], -1)
    tri = atlas.vertices[atlas.faces[np.maximum(face, 0)]]  # [S,S,3,3]
    points = (tri * w[..., None]).sum(-2)
    n = np.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return TexelSurface(face, points, n)


def _bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    x, y = np.clip(x - 0.5, 0, w - 1), np.clip(y - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    return ((image[y0, x0] * (1 - fx) + image[y0, x1] * fx) * (1 - fy)
            + (image[y1, x0] * (1 - fx) + image[y1, x1] * fx) * fy)


View = Tuple[np.ndarray, np.ndarray, np.ndarray]  # (K [3,3], OpenCV w2c [4,4], RGB float [H,W,3] in [0,1])


def _samples(surface: TexelSurface, mesh_scene, views: Sequence[View]):
    """Per view: (texel indices, colours [n,3], weights [n]) of the texels it sees."""
    valid = np.flatnonzero(surface.face.ravel() >= 0)
    pts, nrm = surface.points.reshape(-1, 3)[valid], surface.normals.reshape(-1, 3)[valid]
    for K, w2c, image in views:
        h, w = image.shape[:2]
        cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
        z = cam[:, 2]
        ok = z > 1e-6
        px = cam @ K.T
        x, y = px[:, 0] / np.maximum(z, 1e-12), px[:, 1] / np.maximum(z, 1e-12)
        ok &= (x >= 0) & (x < w) & (y >= 0) & (y < h)
        centre = -w2c[:3, :3].T @ w2c[:3, 3]
        to_cam = centre - pts
        dist = np.linalg.norm(to_cam, axis=1)
        cos = (nrm * to_cam).sum(1) / np.maximum(dist, 1e-12)
        ok &= cos > 0.05
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            continue
        # visibility: the mesh's own depth along the ray through the texel's point
        dirs = pts[idx] - centre
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        rays = np.concatenate([np.broadcast_to(centre, dirs.shape), dirs], 1).astype(np.float32)
        t = mesh_scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        seen = np.abs(t - dist[idx]) <= DEPTH_TOLERANCE * dist[idx]
        idx = idx[seen]
        yield valid[idx], _bilinear(image, x[idx], y[idx]), cos[idx] ** 2 / dist[idx]


def bake_texture(atlas: Atlas, size: int, views: Iterable[View],
                 progress: Callable[[Sequence[View]], Iterable[View]] = lambda v: v) -> np.ndarray:
    """The texture [size,size,3] uint8 of the atlas baked from the views (see the module docstring)."""
    views = list(views)
    surface = texel_surface(atlas, size)
    mesh_scene = o3d.t.geometry.RaycastingScene()
    mesh_scene.add_triangles(o3d.core.Tensor(atlas.vertices.astype(np.float32)), o3d.core.Tensor(atlas.faces.astype(np.uint32)))
    n = size * size
    total, weight = np.zeros((n, 3)), np.zeros(n)
    for idx, colour, w in _samples(surface, mesh_scene, progress(views)):
        np.add.at(weight, idx, w)
        np.add.at(total, idx, colour * w[:, None])
    first = total / np.maximum(weight, 1e-12)[:, None]
    total2, weight2 = np.zeros((n, 3)), np.zeros(n)
    for idx, colour, w in _samples(surface, mesh_scene, views):
        keep = np.abs(colour - first[idx]).max(1) <= OUTLIER
        np.add.at(weight2, idx[keep], w[keep])
        np.add.at(total2, idx[keep], colour[keep] * w[keep, None])
    colour = np.where((weight2 > 0)[:, None], total2 / np.maximum(weight2, 1e-12)[:, None], first)
    filled = weight > 0
    texture = dilate(colour.reshape(size, size, 3), filled.reshape(size, size))
    return np.clip(np.round(texture * 255), 0, 255).astype(np.uint8)


def bake_face_colors(atlas: Atlas, size: int, face_rgb: np.ndarray) -> np.ndarray:
    """The texture [size,size,3] uint8 whose texels carry their triangle's colour (`face_rgb` [F,3] in
    [0,1], in the atlas's face order, which is the input mesh's), dilated like a baked one."""
    surface = texel_surface(atlas, size)
    filled = surface.face >= 0
    texture = dilate(np.where(filled[..., None], face_rgb[np.maximum(surface.face, 0)], 0.0), filled)
    return np.clip(np.round(texture * 255), 0, 255).astype(np.uint8)


def dilate(image: np.ndarray, filled: np.ndarray, rings: int = DILATE_PX) -> np.ndarray:
    """Fill unfilled pixels from filled neighbours, ring by ring; what is left gets the mean colour."""
    img, done = image.copy(), filled.copy()
    for _ in range(rings):
        if done.all():
            break
        acc, cnt = np.zeros_like(img), np.zeros(done.shape)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                shifted = np.roll(np.roll(done, dy, 0), dx, 1)
                acc += np.roll(np.roll(img * done[..., None], dy, 0), dx, 1)
                cnt += shifted
        grow = ~done & (cnt > 0)
        img[grow] = acc[grow] / cnt[grow, None]
        done = done | grow
    mean = img[filled].mean(0) if filled.any() else np.full(3, 0.5)
    img[~done] = mean
    return img


def write_textured(path: Path, vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, texture: np.ndarray) -> list:
    """Write a textured mesh (OBJ+MTL+PNG, GLB, or PLY+PNG by the suffix) atomically; returns the files."""
    import trimesh
    from PIL import Image

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".obj", ".glb", ".ply"):
        raise ValueError(f"{path}: a textured mesh is .obj, .glb or .ply")
    path.parent.mkdir(parents=True, exist_ok=True)
    image = Image.fromarray(texture)
    material = trimesh.visual.material.SimpleMaterial(image=image, name=path.stem)  # OBJ: <stem>.mtl / <stem>.png
    mesh = trimesh.Trimesh(vertices, faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uvs, material=material))
    tmp = path.parent / f".{path.stem}.tmp"
    tmp.mkdir(exist_ok=True)
    try:
        if suffix == ".obj":
            files = trimesh.exchange.obj.export_obj(mesh, include_texture=True, mtl_name=f"{path.stem}.mtl",
                                                    return_texture=True)
            text, extra = files
            (tmp / path.name).write_text(text)
            for name, data in extra.items():
                (tmp / name).write_bytes(data)
        elif suffix == ".glb":
            (tmp / path.name).write_bytes(mesh.export(file_type="glb"))
        else:
            (tmp / path.name).write_bytes(trimesh.exchange.ply.export_ply(mesh, include_attributes=True))
            image.save(tmp / f"{path.stem}.png")
        written = []
        for f in sorted(tmp.iterdir(), key=lambda p: p.name == path.name):  # the mesh last: it names the others
            os.replace(f, path.parent / f.name)
            written.append(path.parent / f.name)
        return written
    finally:
        for f in tmp.iterdir():
            f.unlink()
        tmp.rmdir()

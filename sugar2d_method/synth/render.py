"""Exact CPU ray casting of a textured mesh (+ optional ground plane) with Open3D's RaycastingScene.

Per view: RGB (2x2 supersampled, textured by barycentric UV lookup or tri-planar mapping of a
photo, Lambertian shading under a fixed world light, so colours are view-independent), and at
pixel centres the exact z-depth, world normal (facing the camera) and object mask.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import open3d as o3d

from .meshes import GTMesh

LIGHT = np.array([0.3, 1.0, 0.5]) / np.linalg.norm([0.3, 1.0, 0.5])
AMBIENT = 0.35
OBJECT_ID, PLANE_ID = 0, 1
PLANE_HALF = 4.0  # the ground is a square of side 2 × this (object radius 1), at the object's lowest point


def ground_plane(mesh: GTMesh) -> tuple[np.ndarray, np.ndarray, float]:
    """The ground quad under the object: vertices [4,3], faces [2,3] (facing up, +y) and its height y."""
    y = float(mesh.vertices[:, 1].min()) - 1e-3
    s = PLANE_HALF
    pv = np.array([[-s, y, -s], [s, y, -s], [s, y, s], [-s, y, s]], dtype=np.float64)
    return pv, np.array([[0, 2, 1], [0, 3, 2]], dtype=np.int64), y


def ground_uv(xz: np.ndarray, tiles: float) -> np.ndarray:
    """Texture coordinates of ground points (x, z) [...,2]: the photo covers the square `tiles`² times."""
    return (xz + PLANE_HALF) / (2 * PLANE_HALF) * tiles


@dataclass
class View:
    rgb: np.ndarray  # [H,W,3] uint8
    depth: np.ndarray  # [H,W] float32 z-depth, 0 where no surface
    normal: np.ndarray  # [H,W,3] float32 world normals facing the camera, 0 where no surface
    mask: np.ndarray  # [H,W] bool: the object (not the plane) is hit at the pixel centre
    seen_faces: np.ndarray  # ids of the object triangles hit by any ray of the view


def bilinear(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample an [h,w,3] float texture at uv [...,2] in [0,1] (v up, OBJ convention), wrapping."""
    h, w = texture.shape[:2]
    x = (uv[..., 0] % 1.0) * w - 0.5
    y = (1.0 - uv[..., 1] % 1.0) * h - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    x0, x1 = x0 % w, (x0 + 1) % w
    y0, y1 = y0 % h, (y0 + 1) % h
    top = texture[y0, x0] * (1 - fx) + texture[y0, x1] * fx
    bottom = texture[y1, x0] * (1 - fx) + texture[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


class SceneRenderer:
    """Ray caster for one GT mesh with a photo texture and an optional textured plane below it."""

    def __init__(self, mesh: GTMesh, texture: np.ndarray, plane_texture: Optional[np.ndarray], plane_tiles: float = 1.0) -> None:
        self.mesh = mesh
        self.texture = texture
        self.plane_texture = plane_texture
        self.plane_tiles = plane_tiles
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
        if plane_texture is not None:
            pv, pf, _ = ground_plane(mesh)
            self.scene.add_triangles(o3d.core.Tensor(pv.astype(np.float32)), o3d.core.Tensor(pf.astype(np.uint32)))

    def _cast(self, c2w: np.ndarray, K: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> dict:
        """Cast rays through pixel positions (xs, ys) [H,W]; directions have camera z = 1, so the
        hit distance is the z-depth."""
        dirs_c = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], -1)
        dirs = dirs_c @ c2w[:3, :3].T
        rays = np.concatenate([np.broadcast_to(c2w[:3, 3], dirs.shape), dirs], -1).astype(np.float32)
        hit = self.scene.cast_rays(o3d.core.Tensor(rays))
        return {"t": hit["t_hit"].numpy(), "geom": hit["geometry_ids"].numpy(), "prim": hit["primitive_ids"].numpy(),
                "bary": hit["primitive_uvs"].numpy(), "normal": hit["primitive_normals"].numpy(), "dirs": dirs,
                "origin": c2w[:3, 3]}

    def _shade(self, hit: dict) -> np.ndarray:
        """Linear RGB in [0,1] of the hits (black where nothing is hit)."""
        t = hit["t"]
        found = np.isfinite(t)
        out = np.zeros(t.shape + (3,))
        points = hit["dirs"] * np.where(found, t, 0)[..., None]
        n = hit["normal"].astype(np.float64)
        shade = AMBIENT + (1 - AMBIENT) * np.abs(n @ LIGHT)
        obj = found & (hit["geom"] == OBJECT_ID)
        if obj.any():
            out[obj] = self._object_albedo(hit, obj, points) * shade[obj, None]
        if self.plane_texture is not None:
            pl = found & (hit["geom"] == PLANE_ID)
            if pl.any():
                world = hit["origin"] + points[pl]
                # by default the photo covers the plane once: a repeating texture gives SfM false matches
                out[pl] = bilinear(self.plane_texture, ground_uv(world[:, [0, 2]], self.plane_tiles)) * shade[pl, None]
        return out

    def _object_albedo(self, hit: dict, sel: np.ndarray, points: np.ndarray) -> np.ndarray:
        faces = self.mesh.faces[hit["prim"][sel].astype(np.int64)]
        b = hit["bary"][sel].astype(np.float64)
        w = np.stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], -1)
        if self.mesh.uvs is not None:
            uv = (self.mesh.uvs[faces] * w[..., None]).sum(1)
            return bilinear(self.texture, uv)
        # tri-planar: blend three axis-aligned projections by the squared normal components
        p = (self.mesh.vertices[faces] * w[..., None]).sum(1)
        n2 = hit["normal"][sel].astype(np.float64) ** 2
        n2 = n2 / n2.sum(1, keepdims=True)
        return sum(n2[:, i : i + 1] * bilinear(self.texture, p[:, [j, k]] * 0.5 + 0.5) for i, (j, k) in enumerate([(1, 2), (0, 2), (0, 1)]))

    def render(self, c2w: np.ndarray, K: np.ndarray, width: int, height: int) -> View:
        """One view from an OpenCV camera-to-world matrix and pixel intrinsics."""
        jj, ii = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        rgb = np.zeros((height, width, 3))
        seen = []
        for ox in (0.25, 0.75):
            for oy in (0.25, 0.75):
                hit = self._cast(c2w, K, jj + ox, ii + oy)
                rgb += self._shade(hit) / 4
                seen.append(hit["prim"][np.isfinite(hit["t"]) & (hit["geom"] == OBJECT_ID)])
        centre = self._cast(c2w, K, jj + 0.5, ii + 0.5)
        found = np.isfinite(centre["t"])
        seen.append(centre["prim"][found & (centre["geom"] == OBJECT_ID)])
        n = centre["normal"].astype(np.float64)
        n = n * np.where((n * centre["dirs"]).sum(-1, keepdims=True) > 0, -1.0, 1.0)
        return View(
            rgb=np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8),
            depth=np.where(found, centre["t"], 0).astype(np.float32),
            normal=np.where(found[..., None], n, 0).astype(np.float32),
            mask=found & (centre["geom"] == OBJECT_ID),
            seen_faces=np.unique(np.concatenate(seen)).astype(np.int64),
        )

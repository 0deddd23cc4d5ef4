"""Evaluation on scenes with a ground: the object crop above the ground, and the ground's flatness.

A scene from `sugar2d-synth` with a ground records `sugar2d_synth.object_bbox` (the object's box in
the world frame) and `sugar2d_synth.ground` (its height y, world +y up). A reconstructed mesh of such
a scene holds the object, the ground and whatever the method made of the sky and the horizon:
- `crop_object` keeps the triangles whose vertices all lie in the object's box grown by
  `BOX_MARGIN` of its diagonal and above the ground by `GROUND_BAND` of it (applied to the GT mesh
  too, so both sides describe the same surface);
- `ground_flatness` samples the mesh in a ring around the object (horizontal distance from the box
  centre between `RING` × the box's horizontal half-diagonal), within `SLAB` of the diagonal from
  the ground's height, and gives the rms of the height above the ground there (a perfect plane: 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .mesh_metrics import sample_surface

BOX_MARGIN = 0.05  # grow the object's box by this fraction of its diagonal
GROUND_BAND = 0.01  # and drop what lies less than this fraction of the diagonal above the ground
RING = (1.25, 2.0)  # the flatness ring, in box horizontal half-diagonals from its centre
SLAB = 0.1  # only points this close to the ground height (× diagonal) count as ground


@dataclass(frozen=True)
class ObjectRegion:
    box_min: np.ndarray  # [3] the object's box in the world frame
    box_max: np.ndarray
    ground_y: Optional[float]  # the ground's height (+y up), None without a ground

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.box_max - self.box_min))

    @classmethod
    def from_meta(cls, meta: dict) -> Optional["ObjectRegion"]:
        """The region of a sugar2d-synth scene's transforms.json, or None if it has no ground."""
        synth = meta.get("sugar2d_synth") or {}
        if "ground" not in synth or "object_bbox" not in synth:
            return None
        lo, hi = (np.asarray(b, dtype=np.float64) for b in synth["object_bbox"])
        return cls(lo, hi, float(synth["ground"]["y"]))


def object_centre(region: Optional[ObjectRegion], gt_vertices: np.ndarray) -> np.ndarray:
    """The object's box centre, or without a region (no ground) the GT mesh's bounding-box centre."""
    if region is not None:
        return (region.box_min + region.box_max) / 2
    return (gt_vertices.min(0) + gt_vertices.max(0)) / 2


def pixel_footprint(meta: dict, centre: np.ndarray) -> float:
    """The size of one image pixel at the object's distance: the median over the views of the camera's
    distance to `centre` (the object's box centre) divided by its focal length (pixels)."""
    from .oracle import frame_camera

    if not meta.get("frames"):
        raise ValueError("--scene: transforms.json has no frames (expected the scene's cameras)")
    sizes = []
    for frame in meta["frames"]:
        K, c2w = frame_camera(meta, frame)
        sizes.append(np.linalg.norm(c2w[:3, 3] - centre) / K[0, 0])
    return float(np.median(sizes))


def crop_object(vertices: np.ndarray, faces: np.ndarray, region: ObjectRegion) -> np.ndarray:
    """The faces [F',3] of the mesh inside the object's crop (see the module docstring)."""
    margin = BOX_MARGIN * region.diagonal
    inside = np.all((vertices >= region.box_min - margin) & (vertices <= region.box_max + margin), axis=1)
    if region.ground_y is not None:
        inside &= vertices[:, 1] > region.ground_y + GROUND_BAND * region.diagonal
    return faces[inside[faces].all(axis=1)]


@dataclass
class Flatness:
    rms: float  # rms height of the ground samples above the ground (world units); nan without samples
    rms_rel: float  # the same, / the object's box diagonal
    samples: int  # ground samples in the ring

    def as_dict(self) -> dict:
        return {"ground_rms": self.rms, "ground_rms_rel": self.rms_rel, "ground_samples": self.samples}


def ring_heights(vertices: np.ndarray, faces: np.ndarray, region: ObjectRegion, samples: int = 200000,
                 seed: int = 0) -> np.ndarray:
    """Heights above the ground [n] of the mesh's samples on the flatness ring (see the module docstring)."""
    if region.ground_y is None:
        raise ValueError("ground flatness: the scene has no ground")
    pts, _ = sample_surface(vertices, faces, samples, np.random.default_rng(seed))
    centre = (region.box_min + region.box_max) / 2
    half = 0.5 * float(np.linalg.norm((region.box_max - region.box_min)[[0, 2]]))
    r = np.linalg.norm(pts[:, [0, 2]] - centre[[0, 2]], axis=1)
    height = pts[:, 1] - region.ground_y
    keep = (r >= RING[0] * half) & (r <= RING[1] * half) & (np.abs(height) <= SLAB * region.diagonal)
    return height[keep]


def ground_flatness(vertices: np.ndarray, faces: np.ndarray, region: ObjectRegion, samples: int = 200000,
                    seed: int = 0) -> Flatness:
    """Height rms of the mesh's ground in the ring around the object (see the module docstring)."""
    height = ring_heights(vertices, faces, region, samples, seed)
    if not len(height):
        return Flatness(float("nan"), float("nan"), 0)
    rms = float(np.sqrt(np.mean(height ** 2)))
    return Flatness(rms, rms / region.diagonal, len(height))


def compare_in_region(gt_v: np.ndarray, gt_f: np.ndarray, pred_v: np.ndarray, pred_f: np.ndarray,
                      region: Optional[ObjectRegion], samples: int = 200000, seed: int = 0):
    """`compare_meshes` on the object crop of both meshes (the whole meshes without a region), and
    the predicted mesh's ground flatness (None without a region)."""
    from .mesh_metrics import compare_meshes

    if region is None:
        return compare_meshes(gt_v, gt_f, pred_v, pred_f, samples=samples, seed=seed), None
    gt_c, pred_c = crop_object(gt_v, gt_f, region), crop_object(pred_v, pred_f, region)
    if len(pred_c) == 0:
        raise ValueError("the predicted mesh has no triangle in the object's crop (above the ground, inside its box)")
    metrics = compare_meshes(gt_v, gt_c, pred_v, pred_c, samples=samples, seed=seed)
    return metrics, ground_flatness(pred_v, pred_f, region, samples, seed)

"""Physically based photos of a synthetic scene with Mitsuba 3 (`sugar2d-synth --renderer pathtrace`).

Why Mitsuba 3 and not Blender's `bpy`: a 61 MB wheel (bpy is about 1 GB installed) whose `scalar_rgb`
variant path-traces on any CPU with no system libraries, deterministically for a given seed, from a
Python dict; it is the optional extra `sugar2d[realistic]` (`pip install -e ".[realistic]"`).

The scene is the ray caster's geometry (`render.py`: the same object mesh and ground quad), so the
exact GT maps of `SceneRenderer` (depth, normals, mask at pixel centres) describe these photos too:
- object: a principled BSDF (dielectric, `object_specular` 0.5, roughness `object_roughness`): the
  photo texture as its base colour (by UV, or tri-planar vertex colours for meshes without UVs), with
  specular highlights that move with the view (`object_specular` 0: a diffuse object);
- ground: diffuse, the gravel photo once over the quad (or tiled `ground_tiles`² times: a repeating
  texture);
- light: a sky (an environment map from hazy horizon to blue zenith, visible above the horizon and
  beyond the ground's edge) and a sun (directional, casting shadows);
- camera: `spp` path-traced samples per pixel (render noise), then sensor noise (shot noise of std
  `sensor_noise` at white, read noise of half that), clipping and the sRGB curve to 8 bits.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from .meshes import GTMesh
from .render import SceneRenderer, View, bilinear, ground_plane, ground_uv

SKY_ZENITH = np.array([0.18, 0.32, 0.65])  # linear radiance of the sky straight up
SKY_HORIZON = np.array([0.55, 0.6, 0.68])  # ... and at the horizon (haze)
BELOW_HORIZON = np.array([0.12, 0.11, 0.1])  # the far land beyond the ground's edge


@dataclass(frozen=True)
class PathTraceSettings:
    spp: int = 32  # path-traced samples per pixel (fewer: more render noise)
    max_depth: int = 6  # path length (bounces + 1)
    object_roughness: float = 0.4  # roughness of the object's principled BSDF (GGX α = roughness²)
    object_specular: float = 0.5  # its specular amount (0 = no highlights: a diffuse object)
    sun_elevation_deg: float = 45.0  # the sun's height above the horizon
    sun_azimuth_deg: float = 35.0  # its direction around +y, from +z towards +x
    sun_irradiance: float = 2.5  # linear; the sky's radiance is ~0.2-0.6
    sensor_noise: float = 0.01  # shot-noise std at full white (read noise: half of it)
    ground_tiles: float = 1.0  # the ground photo covers the ground this many times per side


def _mitsuba():
    try:
        import mitsuba as mi
    except ImportError:
        raise ValueError("--renderer pathtrace needs Mitsuba 3: pip install -e \".[realistic]\"") from None
    mi.set_variant("scalar_rgb")
    return mi


def sky_map(width: int = 256) -> np.ndarray:
    """An equirectangular sky [H=width/2, W, 3] (Mitsuba's convention: row 0 is straight up, +y)."""
    h = width // 2
    elevation = np.pi / 2 - (np.arange(h) + 0.5) / h * np.pi  # +π/2 (up) .. -π/2 (down)
    t = np.clip(np.sin(elevation), 0, 1)[:, None] ** 0.5
    rows = np.where(elevation[:, None] >= 0, SKY_HORIZON * (1 - t) + SKY_ZENITH * t, BELOW_HORIZON)
    return np.repeat(rows[:, None, :], width, axis=1).astype(np.float32)


def linear(srgb: np.ndarray) -> np.ndarray:
    """sRGB-encoded colours in [0,1] to linear reflectance (a photo used as albedo)."""
    return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, uv: Optional[np.ndarray] = None,
              colors: Optional[np.ndarray] = None) -> None:
    """A binary PLY Mitsuba reads: per-vertex (u, v) or linear colours (r, g, b in 0..1, floats)."""
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("u", "<f4"), ("v", "<f4")] if uv is not None else []) \
        + ([("r", "<f4"), ("g", "<f4"), ("b", "<f4")] if colors is not None else [])
    verts = np.empty(len(vertices), dtype=fields)
    for k, name in enumerate("xyz"):
        verts[name] = vertices[:, k]
    if uv is not None:
        verts["u"], verts["v"] = uv[:, 0], uv[:, 1]
    if colors is not None:
        verts["r"], verts["g"], verts["b"] = np.clip(colors, 0, 1).T
    tris = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    tris["n"], tris["i"] = 3, faces
    types = {"<f4": "float"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}"]
    header += [f"property {types[t]} {n}" for n, t in fields]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode())
        f.write(verts.tobytes())
        f.write(tris.tobytes())


def triplanar_vertex_colors(mesh: GTMesh, texture: np.ndarray) -> np.ndarray:
    """Per-vertex colours of the tri-planar photo mapping `render.py` uses for meshes without UVs."""
    v = mesh.vertices
    fn = np.cross(v[mesh.faces[:, 1]] - v[mesh.faces[:, 0]], v[mesh.faces[:, 2]] - v[mesh.faces[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, mesh.faces[:, k], fn)
    n2 = n ** 2 / np.maximum((n ** 2).sum(1, keepdims=True), 1e-12)
    return sum(n2[:, i : i + 1] * bilinear(texture, v[:, [j, k]] * 0.5 + 0.5) for i, (j, k) in enumerate([(1, 2), (0, 2), (0, 1)]))


class PathTracedRenderer:
    """Photos by Mitsuba, GT maps by the ray caster on the same geometry (see the module docstring)."""

    def __init__(self, mesh: GTMesh, texture: np.ndarray, ground_texture: Optional[np.ndarray],
                 settings: PathTraceSettings = PathTraceSettings(), seed: int = 0) -> None:
        self.mi = mi = _mitsuba()
        self.settings, self.seed = settings, seed
        self.truth = SceneRenderer(mesh, texture, ground_texture, settings.ground_tiles)
        self._tmp = tempfile.TemporaryDirectory(prefix="sugar2d-pathtrace-")
        tmp = Path(self._tmp.name)
        if mesh.uvs is not None:
            write_ply(tmp / "object.ply", mesh.vertices, mesh.faces, uv=mesh.uvs)
            albedo = {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(linear(texture)[::-1].astype(np.float32))),
                      "raw": True, "filter_type": "bilinear"}
        else:
            write_ply(tmp / "object.ply", mesh.vertices, mesh.faces, colors=linear(triplanar_vertex_colors(mesh, texture)))
            albedo = {"type": "mesh_attribute", "name": "vertex_color"}
        az, el = np.radians(settings.sun_azimuth_deg), np.radians(settings.sun_elevation_deg)
        to_sun = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        self.scene_dict = {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": settings.max_depth},
            "object": {"type": "ply", "filename": str(tmp / "object.ply"), "face_normals": True,
                       "bsdf": {"type": "principled", "base_color": albedo, "roughness": settings.object_roughness,
                                "specular": settings.object_specular}},
            "sky": {"type": "envmap", "bitmap": mi.Bitmap(sky_map())},
            "sun": {"type": "directional", "direction": (-to_sun).tolist(),
                    "irradiance": {"type": "rgb", "value": settings.sun_irradiance}},
        }
        if ground_texture is not None:
            pv, pf, _ = ground_plane(mesh)
            write_ply(tmp / "ground.ply", pv, pf, uv=ground_uv(pv[:, [0, 2]], settings.ground_tiles))
            self.scene_dict["ground"] = {
                "type": "ply", "filename": str(tmp / "ground.ply"), "face_normals": True,
                "bsdf": {"type": "diffuse", "reflectance": {
                    "type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(linear(ground_texture)[::-1].astype(np.float32))),
                    "raw": True, "filter_type": "bilinear", "wrap_mode": "repeat"}}}

    def photo(self, index: int, c2w: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
        """The linear radiance image [H,W,3] of view `index` (OpenCV camera-to-world c2w, intrinsics K)."""
        mi = self.mi
        to_world = c2w @ np.diag([-1.0, -1.0, 1.0, 1.0])  # Mitsuba's camera: x left, y up, z forward
        sensor = {
            "type": "perspective", "fov_axis": "x", "fov": float(np.degrees(2 * np.arctan(width / 2 / K[0, 0]))),
            "principal_point_offset_x": float((K[0, 2] - width / 2) / width),
            "principal_point_offset_y": float((K[1, 2] - height / 2) / height),
            "to_world": mi.ScalarTransform4f(to_world.tolist()),
            "film": {"type": "hdrfilm", "width": width, "height": height, "pixel_format": "rgb", "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": self.settings.spp},
        }
        scene = mi.load_dict({**self.scene_dict, "sensor": sensor})
        return np.array(mi.render(scene, seed=self.seed * 100003 + index), dtype=np.float64)

    def develop(self, radiance: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sensor noise, clipping, the sRGB curve, 8 bits."""
        x = np.clip(radiance, 0, None)
        sigma = np.sqrt(self.settings.sensor_noise ** 2 * x + (self.settings.sensor_noise / 2) ** 2)
        x = np.clip(x + sigma * rng.standard_normal(x.shape), 0, 1)
        srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
        return np.round(srgb * 255).astype(np.uint8)

    def render(self, index: int, c2w: np.ndarray, K: np.ndarray, width: int, height: int) -> View:
        """The view's GT maps (ray caster) with the path-traced, developed photo as its RGB."""
        view = self.truth.render(c2w, K, width, height)
        rng = np.random.default_rng([self.seed, index])
        view.rgb = self.develop(self.photo(index, c2w, K, width, height), rng)
        return view

"""Textured meshes: the atlas, baking a known colour function, OBJ/GLB round trips, the eval subcommand."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from sugar2d_method.eval.texture_views import ColouredMesh, load_coloured_mesh, photo_errors
from sugar2d_method.mesh.texture import bake_texture, texel_surface, uv_atlas, write_textured
from sugar2d_method.synth.cameras import look_at


def colour_of(points: np.ndarray, k: float = 1.0) -> np.ndarray:
    """The known colour function on the surface (k scales its frequencies)."""
    return np.stack([0.5 + 0.4 * np.sin(3 * k * points[:, 0]), 0.5 + 0.4 * np.cos(2 * k * points[:, 1]),
                     0.5 + 0.3 * np.sin(2 * k * points[:, 2] + 1)], 1)


def sphere(subdivisions: int = 4):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices), np.asarray(m.faces)


def views_of(vertices, faces, n: int = 16, size: int = 96, k: float = 1.0):
    """Exact renders of the coloured sphere (colour_of the hit point) from n cameras around it."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    K = np.array([[100.0, 0, size / 2], [0, 100.0, size / 2], [0, 0, 1]])
    xs, ys = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    out = []
    for i in range(n):
        a, e = 2 * np.pi * i / n, 0.5 * np.sin(i)
        c2w = look_at(3.0 * np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
        dirs = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], -1) @ c2w[:3, :3].T
        rays = np.concatenate([np.broadcast_to(c2w[:3, 3], dirs.shape), dirs], -1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        hit = np.isfinite(t)
        image = np.zeros((size, size, 3))
        image[hit] = colour_of(c2w[:3, 3] + dirs[hit] * t[hit, None], k)
        out.append((K, np.linalg.inv(c2w), image))
    return out


def test_atlas_covers_every_face_without_overlap():
    v, f = sphere()
    atlas = uv_atlas(v, f)
    assert len(atlas.faces) == len(f) and np.allclose(atlas.vertices, v[atlas.vmap])
    assert atlas.uvs.min() >= 0 and atlas.uvs.max() <= 1
    uv = atlas.uvs[atlas.faces]
    area = 0.5 * np.abs(np.cross(uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]))
    assert (area > 0).all()  # every face has its own piece of the atlas
    surface = texel_surface(atlas, 1024)
    covered = (surface.face >= 0).mean()
    assert covered == pytest.approx(area.sum(), rel=0.02)  # overlapping charts would cover less than their area
    hit = np.bincount(surface.face[surface.face >= 0], minlength=len(f))
    assert (hit > 0).mean() > 0.99  # (all but sliver faces smaller than a texel)


def test_a_known_colour_function_bakes_to_within_a_small_error():
    v, f = sphere()
    atlas = uv_atlas(v, f)
    texture = bake_texture(atlas, 256, views_of(v, f))
    surface = texel_surface(atlas, 256)
    inside = surface.face >= 0
    err = np.abs(texture[inside] / 255.0 - colour_of(surface.points[inside]))
    assert np.median(err) < 0.02 and np.percentile(err, 95) < 0.06


def test_textured_beats_vertex_colours_at_the_same_face_count_and_round_trips(tmp_path):
    v, f = sphere(3)  # 1280 faces, colours finer than its vertices
    atlas = uv_atlas(v, f)
    views = views_of(v, f, n=16, k=4.0)
    texture = bake_texture(atlas, 256, views[::2])  # trained on half the views
    obj = write_textured(tmp_path / "m.obj", atlas.vertices, atlas.faces, atlas.uvs, texture)
    glb = write_textured(tmp_path / "m.glb", atlas.vertices, atlas.faces, atlas.uvs, texture)
    assert sorted(p.name for p in obj) == ["m.mtl", "m.obj", "m.png"] and [p.name for p in glb] == ["m.glb"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.glb", "m.mtl", "m.obj", "m.png"]  # nothing temporary left
    for path in (tmp_path / "m.obj", tmp_path / "m.glb"):
        back = load_coloured_mesh(path)
        assert back.texture is not None and back.texture.shape == (256, 256, 3)
        np.testing.assert_allclose(back.texture, texture / 255.0, atol=1 / 255)
    # the held-out half, rendered from both colourings of the same mesh
    from sugar2d_method.eval.texture_views import render

    textured = load_coloured_mesh(tmp_path / "m.obj")
    vertex = ColouredMesh(v, f, colors=colour_of(v, 4.0))  # the exact colour at every vertex: the best vertex colours can do
    def psnr(mesh):
        out = []
        for K, w2c, image in views[1::2]:
            rgb, covered = render(mesh, K, np.linalg.inv(w2c), 96, 96)
            out.append(-10 * np.log10(((rgb[covered] - image[covered]) ** 2).mean()))
        return np.mean(out)
    assert psnr(textured) > psnr(vertex) + 1.0


def test_bad_input_is_refused_in_one_line(tmp_path):
    v, f = sphere()
    atlas = uv_atlas(v, f)
    with pytest.raises(ValueError, match=r"m.stl: a textured mesh is .obj, .glb or .ply"):
        write_textured(tmp_path / "m.stl", atlas.vertices, atlas.faces, atlas.uvs, np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="the mesh has no triangles"):
        uv_atlas(v, np.zeros((0, 3), np.int64))
    from sugar2d_method.cli.export import MeshExport, export_mesh

    with pytest.raises(ValueError, match="--format glb: only for textured meshes"):
        export_mesh(MeshExport(load_config=tmp_path / "none.yml", output_dir=tmp_path, format="glb"))
    from sugar2d_method.mesh.extract import MeshExtractionConfig
    from sugar2d_method.mesh.object_select import ObjectSelectConfig

    with pytest.raises(ValueError, match="--texture-source gaussians: .* baked as is"):
        export_mesh(MeshExport(load_config=tmp_path / "none.yml", output_dir=tmp_path, texture=True, texture_source="gaussians",
                               extraction=MeshExtractionConfig(select=ObjectSelectConfig(target_faces=100))))
    plain = o3d.geometry.TriangleMesh.create_box()
    o3d.io.write_triangle_mesh(str(tmp_path / "plain.ply"), plain)
    with pytest.raises(ValueError, match="neither a texture .* nor vertex colours"):
        load_coloured_mesh(tmp_path / "plain.ply")


def test_eval_texture_subcommand_on_a_synthetic_scene(tmp_path):
    from sugar2d_method.eval.texture_views import scene_training_views
    from sugar2d_method.synth.scene import SynthConfig, write_scene

    scene = tmp_path / "bunny"
    write_scene(scene, SynthConfig(views=10, width=96, height=72))
    gt = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply"))
    atlas = uv_atlas(np.asarray(gt.vertices), np.asarray(gt.triangles))
    texture = bake_texture(atlas, 512, scene_training_views(scene))
    write_textured(tmp_path / "t.obj", atlas.vertices, atlas.faces, atlas.uvs, texture)
    exe = str(Path(sys.executable).parent / "sugar2d-eval")
    out = subprocess.run([exe, "texture", "--scene", str(scene), "--meshes", str(tmp_path / "t.obj"), "--json", "-"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    row = json.loads(out.stdout)["meshes"][0]
    assert row["views"] == 1 and row["psnr"] > 22 and 0 < row["coverage"] < 1  # 10 views: nerfstudio holds out 1
    direct = photo_errors(load_coloured_mesh(tmp_path / "t.obj"), scene)
    assert direct["psnr"] == pytest.approx(row["psnr"])

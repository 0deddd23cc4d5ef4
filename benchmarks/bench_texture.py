"""Textured vs vertex-coloured meshes at the same face count, rendered at a scene's held-out views.

The mesh (a stage-1 mesh, or `sugar2d-eval oracle --save-mesh`: fused with vertex colours from the
photos, as the method's meshes are) is decimated to `--faces` (quadric; vertex colours kept), then
its texture is baked from the scene's training views (`mesh/texture.py`, timed), and both colourings
are rendered at nerfstudio's held-out views (`sugar2d-eval texture`'s figures).

  python benchmarks/bench_texture.py --scene demo/bunny --mesh oracle.ply --faces 100000 --size 2048 --out DIR
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from sugar2d_method.eval.texture_views import ColouredMesh, load_coloured_mesh, photo_errors, scene_training_views
from sugar2d_method.mesh.texture import bake_texture, uv_atlas, write_textured


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--mesh", type=Path, required=True)
    ap.add_argument("--faces", type=int, default=100000)
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    mesh = o3d.io.read_triangle_mesh(str(a.mesh))
    if not mesh.has_vertex_colors():
        raise SystemExit(f"{a.mesh}: needs vertex colours (a fused mesh)")
    if len(mesh.triangles) > a.faces:
        mesh = mesh.simplify_quadric_decimation(a.faces)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    a.out.mkdir(parents=True, exist_ok=True)
    o3d.io.write_triangle_mesh(str(a.out / "vertex_colored.ply"), mesh)
    t0 = time.perf_counter()
    atlas = uv_atlas(v, f)
    t1 = time.perf_counter()
    texture = bake_texture(atlas, a.size, scene_training_views(a.scene))
    t2 = time.perf_counter()
    write_textured(a.out / "textured.obj", atlas.vertices, atlas.faces, atlas.uvs, texture)
    result = {"scene": str(a.scene), "mesh": str(a.mesh), "faces": int(len(f)), "texture_size": a.size,
              "atlas_s": round(t1 - t0, 1), "bake_s": round(t2 - t1, 1),
              "textured": photo_errors(load_coloured_mesh(a.out / "textured.obj"), a.scene),
              "vertex_colored": photo_errors(ColouredMesh(v, f, colors=np.asarray(mesh.vertex_colors)), a.scene)}
    print(json.dumps(result, indent=2))
    (a.out / "result.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()

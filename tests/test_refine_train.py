"""`ns-train sugar2d` runs both stages in one command; `sugar2d-refine` runs stage 2 alone."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import trimesh
import open3d as o3d
import pytest

from tests.helpers import run_ok

BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_two_stages_in_one_command_and_stage2_alone(tmp_path):
    scene = tmp_path / "scene"
    run_ok([BIN / "sugar2d-synth", scene, "--views", "10", "--width", "40", "--height", "30", "--priors", "degraded"], tmp_path)
    run_ok([BIN / "ns-train", "sugar2d", "--data", scene, "--output-dir", tmp_path / "out", "--vis", "tensorboard",
         "--timestamp", "run", "--max-num-iterations", "30", "--refine-iterations", "12",
         "--steps-per-eval-image", "1000", "--pipeline.model.mesh.tsdf.mesh-res", "128"], tmp_path)
    run_dir = tmp_path / "out" / "scene" / "sugar2d" / "run"
    stage2 = run_dir / "stage2" / "sugar2d-refine"
    assert (run_dir / "stage1_mesh.ply").is_file() and (stage2 / "config.yml").is_file()
    assert (stage2 / "nerfstudio_models" / "step-000000011.ckpt").is_file()
    times = json.loads((run_dir / "stage_times.json").read_text())
    assert 0 < times["stage1_mesh_s"] < times["stage1_s"] and times["stage1_train_s"] > 0 and times["stage2_s"] > 0
    refined = o3d.io.read_triangle_mesh(str(stage2 / "refined_mesh.ply"))
    coarse = o3d.io.read_triangle_mesh(str(run_dir / "stage1_mesh.ply"))
    assert 0.99 * len(coarse.triangles) <= len(refined.triangles) <= len(coarse.triangles)  # same faces (less degenerate ones)
    surface = o3d.t.geometry.RaycastingScene()
    surface.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(coarse))
    moved = surface.compute_distance(o3d.core.Tensor(np.asarray(refined.vertices, dtype=np.float32))).numpy()
    assert 0 < moved.max() < 0.1  # the vertices moved, a little, in the data's frame
    header = (stage2 / "refined_gaussians.ply").read_bytes()[:3000].decode("latin-1")
    assert "property float scale_2" in header
    exported = run_ok([BIN / "sugar2d-export", "mesh", "--load-config", stage2 / "config.yml", "--output-dir",
                    tmp_path / "export"], tmp_path)
    assert "refined stage-2 mesh" in exported.stdout
    run_ok([BIN / "sugar2d-export", "mesh", "--load-config", stage2 / "config.yml", "--output-dir", tmp_path / "tex",
            "--texture", "--texture-size", "128", "--texture-source", "gaussians", "--format", "obj"], tmp_path)
    assert {"mesh.obj", "mesh.mtl", "mesh.png"} <= {p.name for p in (tmp_path / "tex").iterdir()}
    run_ok([BIN / "sugar2d-export", "mesh", "--load-config", stage2 / "config.yml", "--output-dir", tmp_path / "small",
            "--extraction.select.target-faces", "60"], tmp_path)
    assert len(trimesh.load(tmp_path / "small" / "mesh.ply", force="mesh", process=False).faces) <= 60  # the face budget
    run_ok([BIN / "sugar2d-export", "mesh", "--load-config", stage2 / "config.yml", "--output-dir", tmp_path / "seen",
            "--extraction.keep-seen", "True"], tmp_path)  # the fused mesh's clean-up on the refined one, then the selection
    seen = trimesh.load(tmp_path / "seen" / "mesh.ply", force="mesh", process=False)
    assert 0 < len(seen.faces) <= len(refined.triangles)
    alone = run_ok([BIN / "ns-train", "sugar2d-refine", "--data", scene, "--output-dir", tmp_path / "alone", "--vis",
                 "tensorboard", "--timestamp", "run", "--max-num-iterations", "5", "--steps-per-eval-image", "1000",
                 "--pipeline.model.stage1-run", run_dir, "--pipeline.model.strict-2d", "True"], tmp_path)
    assert "strict 2D surfels" in alone.stdout + alone.stderr
    assert (tmp_path / "alone" / "scene" / "sugar2d-refine" / "run" / "refined_mesh.ply").is_file()

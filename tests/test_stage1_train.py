"""End to end on a CPU: `ns-train sugar2d` on a tiny generated scene, `ns-eval`, and a resume."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sugar2d_method.checkpoints import allow_numpy_scalars

from tests.helpers import run_ok

BIN = Path(sys.executable).parent


def _means(ckpt: Path) -> torch.Tensor:
    allow_numpy_scalars()
    return torch.load(ckpt, map_location="cpu")["pipeline"]["_model.gauss_params.means"]


@pytest.mark.slow
def test_train_eval_and_resume(tmp_path):
    scene = tmp_path / "scene"
    run_ok([BIN / "sugar2d-synth", scene, "--views", "12", "--width", "48", "--height", "36", "--priors", "degraded"], tmp_path)
    common = [BIN / "ns-train", "sugar2d", "--data", scene, "--output-dir", tmp_path / "out", "--vis", "tensorboard",
              "--timestamp", "run", "--steps-per-eval-image", "20", "--stop-after-stage1", "True"]
    out = run_ok([*common, "--max-num-iterations", "40"], tmp_path)
    log = out.stdout + out.stderr
    run_dir = tmp_path / "out" / "scene" / "sugar2d" / "run"
    assert "DBSCAN pruning" in log and "densify cloned" in log
    first = run_dir / "nerfstudio_models" / "step-000000039.ckpt"
    assert first.is_file() and (run_dir / "config.yml").is_file()

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir))
    events.Reload()
    scalars = set(events.Tags()["scalars"])
    for key in ("photometric", "normal_prior", "depth_normal", "distortion"):
        assert f"Train Loss Dict/{key}" in scalars
    assert {"Eval Images/normal", "Eval Images/prior_normal", "Eval Images/depth"} <= set(events.Tags()["images"])

    # stage 1 wrote its mesh (original frame: near the GT object, which has radius 1 at the origin)
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(run_dir / "stage1_mesh.ply"))
    assert len(mesh.triangles) > 100
    assert np.abs(np.asarray(mesh.vertices)).max() < 1.5
    exported = run_ok([BIN / "sugar2d-export", "mesh", "--load-config", run_dir / "config.yml", "--output-dir",
                    tmp_path / "export", "--format", "obj", "--extraction.depth", "expected"], tmp_path)
    assert "original frame" in exported.stdout
    assert "object only (the cameras converge on a focus)" in exported.stdout  # the default for an object capture
    assert len(o3d.io.read_triangle_mesh(str(tmp_path / "export" / "mesh.obj")).triangles) > 100
    run_ok([BIN / "sugar2d-export", "mesh", "--load-config", run_dir / "config.yml", "--output-dir",
            tmp_path / "textured", "--texture", "--texture-size", "256", "--format", "glb"], tmp_path)
    from sugar2d_method.eval.texture_views import load_coloured_mesh

    textured = load_coloured_mesh(tmp_path / "textured" / "mesh.glb")  # baked from the training photos
    assert textured.texture.shape == (256, 256, 3) and textured.texture.std() > 0.02
    assert np.abs(textured.vertices).max() < 1.5  # the data's frame, like the vertex-coloured export
    run_ok([BIN / "sugar2d-export", "gaussians", "--load-config", run_dir / "config.yml", "--output-dir",
         tmp_path / "export"], tmp_path)
    header = (tmp_path / "export" / "surfels.ply").read_bytes()[:4000].decode("latin-1")
    assert "property float scale_1" in header and "scale_2" not in header and "property float rot_3" in header
    bad = subprocess.run([str(BIN / "sugar2d-export"), "mesh", "--load-config", str(tmp_path / "nope.yml"),
                          "--output-dir", str(tmp_path / "x")], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1] == f"sugar2d-export: error: --load-config: no such file {tmp_path / 'nope.yml'}"

    run_ok([BIN / "ns-eval", "--load-config", run_dir / "config.yml", "--output-path", tmp_path / "eval.json"], tmp_path)
    results = json.loads((tmp_path / "eval.json").read_text())["results"]
    assert results["psnr"] > 5 and "ssim" in results

    # resume from the checkpoint: the parameters must keep training (nerfstudio 1.1.5's stale-optimizer bug)
    a = _means(first)
    run_ok([*common, "--max-num-iterations", "10", "--load-dir", run_dir / "nerfstudio_models"], tmp_path)
    second = run_dir / "nerfstudio_models" / "step-000000049.ckpt"
    assert second.is_file()
    b = _means(second)
    assert a.shape == b.shape  # past the densification window of the 40-step schedule
    assert (a - b).abs().max() > 1e-6

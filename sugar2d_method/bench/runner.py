"""Run one nerfstudio method on one scene and measure it: training (wall time), mesh export,
mesh metrics against the scene's ground truth, `ns-eval` image metrics, Gaussian count.

Each run lives in OUT/runs/<scene>/<method>/ and ends with `result.json`; a run whose result
exists is skipped, so an interrupted benchmark resumes. Scene kinds:
- synthetic (`gt_mesh.ply`, e.g. `sugar2d-synth`): nerfstudio-data parser, `sugar2d-eval mesh`
  figures (Chamfer, F@1%, F@0.5%, NC) against the GT mesh in the scene's frame (on a scene with a
  ground: on the object crop, plus the ground's flatness, as `sugar2d-eval mesh --scene`);
- DTU scan (`cameras.npz` + `mask/` + `sparse/0`, 2DGS's preprocessed layout, folder `scan<N>`):
  colmap parser, the DTU Chamfer protocol (`eval/dtu.py`) with `--dtu-root`;
- anything else nerfstudio-data reads: timings and image metrics only.
Every method of one scene gets the same dataparser arguments, hence the same train/eval split.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

TWO_STAGE = {"sugar2d", "sugar2d-strict2d", "sugar2d-strict2d-reg"}  # methods whose final model is stage 2


@dataclass
class BenchSettings:
    """Settings shared by every run of one benchmark."""

    output: Path
    max_num_iterations: Optional[int] = None  # stage-1 / method iterations (None: the method's default)
    refine_iterations: Optional[int] = None  # sugar2d stage-2 iterations (None: 8k)
    res_scale: float = 1.0  # pipeline.datamanager.camera-res-scale-factor
    dtu_root: Optional[Path] = None  # DTU ground truth (ObsMask/, Points/stl/) for DTU scans
    prior_model: Optional[str] = None  # Metric3D ONNX file or name for scenes without priors (default: metric3d-vit-small)
    extra_args: List[str] = field(default_factory=list)  # appended to every ns-train call
    refine_target_faces: int = 0  # sugar2d stage 2: decimation target (0 = the stage-1 mesh as is)
    dataparser_args: List[str] = field(default_factory=list)  # after the dataparser subcommand


def scene_kind(scene: Path) -> str:
    if (scene / "gt_mesh.ply").is_file():
        return "synthetic"
    if (scene / "cameras.npz").is_file() and (scene / "mask").is_dir() and (scene / "sparse" / "0").is_dir():
        return "dtu"
    if (scene / "transforms.json").is_file():
        return "plain"
    raise ValueError(f"--scenes: {scene} is neither a nerfstudio-data scene (transforms.json) nor a DTU scan "
                     "(cameras.npz, mask/, sparse/0)")


def dtu_scan_number(scene: Path) -> int:
    match = re.search(r"(\d+)$", scene.name)
    if match is None:
        raise ValueError(f"--scenes: DTU scan folder {scene} must be named scan<N> (e.g. scan24)")
    return int(match.group(1))


def dataparser_args(scene: Path) -> List[str]:
    """The dataparser subcommand of `ns-train` for a scene (same for every method of the scene)."""
    if scene_kind(scene) == "dtu":
        return ["colmap", "--colmap-path", "sparse/0", "--images-path", "images", "--load-3D-points", "True"]
    return ["nerfstudio-data"]


def _exe(name: str) -> str:
    """A console script of this environment (beside the running Python), else from PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.is_file() else name


def _run(cmd: List[str], log: Path) -> float:
    env = {**os.environ}
    cmd = [_exe(cmd[0]), *cmd[1:]]
    t0 = time.time()
    with open(log, "a") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if proc.returncode != 0:
        tail = log.read_text()[-1500:]
        raise RuntimeError(f"{cmd[0]} failed (exit {proc.returncode}); log {log}:\n{tail}")
    return time.time() - t0


def train_command(scene: Path, method: str, settings: BenchSettings) -> List[str]:
    root = settings.output / "runs" / scene.name
    cmd = ["ns-train", method, "--data", str(scene), "--output-dir", str(root), "--experiment-name", method,
           "--timestamp", "run", "--vis", "tensorboard", "--viewer.quit-on-train-completion", "True",
           "--pipeline.datamanager.camera-res-scale-factor", str(settings.res_scale)]
    if settings.max_num_iterations:
        n = settings.max_num_iterations
        cmd += ["--max-num-iterations", str(n), "--steps-per-save", str(n), "--steps-per-eval-image", str(10 * n),
                "--steps-per-eval-all-images", str(10 * n)]
    if method.startswith("sugar2d"):
        if settings.refine_iterations:
            cmd += ["--refine-iterations", str(settings.refine_iterations)]
        if settings.refine_target_faces:
            cmd += ["--refine-target-faces", str(settings.refine_target_faces)]
        if settings.prior_model:
            cmd += ["--pipeline.datamanager.prior-model", str(settings.prior_model)]
    return cmd + list(settings.extra_args) + dataparser_args(scene) + list(settings.dataparser_args)


def final_config(run: Path, method: str) -> Path:
    """The config.yml of the run's final model (stage 2 for the two-stage sugar2d methods)."""
    config = run / "config.yml"
    if method in TWO_STAGE:
        stage2 = sorted((run / "stage2").glob("*/config.yml"))
        if not stage2:
            raise RuntimeError(f"{run}: the two-stage method {method} left no stage-2 config")
        config = stage2[-1]
    return config


def gaussian_count(config: Path) -> Optional[int]:
    """Number of Gaussians in the latest checkpoint of a run (means of a splat model, or faces of stage 2)."""
    import torch

    ckpts = sorted((config.parent / "nerfstudio_models").glob("step-*.ckpt"))
    if not ckpts:
        return None
    state = torch.load(ckpts[-1], map_location="cpu", weights_only=False)["pipeline"]
    for key, value in state.items():
        if key.endswith("gauss_params.means") or key.endswith("gauss_params.features_dc"):
            return int(value.shape[0])
    return None


def mesh_metrics(scene: Path, mesh: Path, settings: BenchSettings) -> dict:
    import numpy as np
    import open3d as o3d

    kind = scene_kind(scene)
    if kind == "synthetic":
        from sugar2d_method.eval.object_crop import ObjectRegion, compare_in_region
        from sugar2d_method.eval.oracle import load_transforms

        gt, pred = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply")), o3d.io.read_triangle_mesh(str(mesh))
        m, flat = compare_in_region(np.asarray(gt.vertices), np.asarray(gt.triangles), np.asarray(pred.vertices),
                                    np.asarray(pred.triangles), ObjectRegion.from_meta(load_transforms(scene)), samples=200000)
        return {"chamfer": m.chamfer, "fscore_1": m.fscore_1, "fscore_0_5": m.fscore_0_5,
                "normal_consistency": m.normal_consistency, "unit": "scene", **(flat.as_dict() if flat else {})}
    if kind == "dtu":
        if settings.dtu_root is None:
            return {"note": "DTU scan without --dtu-root: no Chamfer"}
        from sugar2d_method.eval.dtu import evaluate_dtu

        r = evaluate_dtu(dtu_scan_number(scene), mesh, settings.dtu_root, scene / "mask", scene / "cameras.npz")
        return {"chamfer": r.chamfer, "accuracy": r.accuracy, "completeness": r.completeness, "unit": "mm"}
    return {}


def run_one(scene: Path, method: str, settings: BenchSettings) -> dict:
    """Train, export, evaluate one (scene, method); returns (and stores) its result, skipping finished runs."""
    run = settings.output / "runs" / scene.name / method / method / "run"
    result_path = settings.output / "runs" / scene.name / f"{method}.result.json"
    if result_path.is_file():
        return json.loads(result_path.read_text())
    log = settings.output / "runs" / scene.name / f"{method}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    train_s = _run(train_command(scene, method, settings), log)
    config = final_config(run, method)
    mesh_dir = settings.output / "meshes" / scene.name / method
    export_s = _run(["sugar2d-export", "mesh", "--load-config", str(config), "--output-dir", str(mesh_dir)], log)
    eval_json = settings.output / "runs" / scene.name / f"{method}.ns-eval.json"
    _run(["ns-eval", "--load-config", str(config), "--output-path", str(eval_json)], log)
    images = json.loads(eval_json.read_text())["results"]
    gaussians = gaussian_count(config)
    result = {
        "scene": scene.name, "method": method, "kind": scene_kind(scene), "train_seconds": round(train_s, 1),
        "export_seconds": round(export_s, 1), "config": str(config), "mesh": str(mesh_dir / "mesh.ply"),
        "gaussians": gaussians,
        "stage1_gaussians": gaussians if config == run / "config.yml" else gaussian_count(run / "config.yml"),
        "psnr": images.get("psnr"), "ssim": images.get("ssim"), "lpips": images.get("lpips"),
        **mesh_metrics(scene, mesh_dir / "mesh.ply", settings),
    }
    tmp = result_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, result_path)
    return result

"""Stage 1 on the bundled synthetic bunny: plain 2DGS vs the full sugar2d stage 1 (CPU).

Both runs use the same scene, iterations, resolution and every 2DGS setting; "plain" turns off what
the paper adds (normal prior loss, prior-depth/normal initialisation, DBSCAN pruning, prior loading).
Priors are the scene's GT maps degraded like a monocular network (`sugar2d-synth --priors degraded`).
Held-out views (nerfstudio's eval split) are rendered at full resolution and compared with the GT.

  python benchmarks/bench_stage1.py --out outputs/bench_stage1 --iterations 1000 --res-scale 0.5

train_seconds includes nerfstudio's start-up and the stage-1 mesh extraction at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from sugar2d_method.cli.eval import views_errors

CONFIGS = {
    "plain-2dgs": ["--pipeline.model.lambda-normal-prior", "0", "--pipeline.model.init-depth-samples", "False",
                   "--pipeline.model.init-normals", "False",
                   "--pipeline.model.dbscan", "False", "--pipeline.datamanager.load-priors", "False"],
    "sugar2d-stage1": [],
}


def train(scene: Path, out: Path, name: str, iterations: int, res_scale: float) -> tuple[Path, float]:
    cmd = ["ns-train", "sugar2d", "--data", str(scene), "--output-dir", str(out), "--experiment-name", name,
           "--timestamp", "run", "--vis", "tensorboard", "--max-num-iterations", str(iterations),
           "--steps-per-eval-image", str(10 * iterations), "--steps-per-save", str(iterations),
           "--pipeline.datamanager.camera-res-scale-factor", str(res_scale), "--stop-after-stage1", "True",
           *CONFIGS[name]]
    t0 = time.time()
    with open(out / f"{name}.log", "w") as log:
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT)
    return out / name / "sugar2d" / "run" / "config.yml", time.time() - t0


def mesh_figures(mesh_path: Path, scene: Path) -> dict:
    """Chamfer / F-score of the stage-1 mesh (written at the end of training) against the GT mesh."""
    import numpy as np
    import open3d as o3d

    from sugar2d_method.eval.mesh_metrics import compare_meshes

    if not mesh_path.is_file():
        return {"mesh": None}
    gt, pred = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply")), o3d.io.read_triangle_mesh(str(mesh_path))
    m = compare_meshes(np.asarray(gt.vertices), np.asarray(gt.triangles), np.asarray(pred.vertices),
                       np.asarray(pred.triangles), samples=200000)
    return {"mesh_chamfer": m.chamfer, "mesh_chamfer_rel": m.chamfer_rel, "mesh_f1": m.fscore_1,
            "mesh_f0_5": m.fscore_0_5, "mesh_nc": m.normal_consistency}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_stage1"))
    ap.add_argument("--scene", type=Path, default=None, help="default: <out>/bunny, generated with degraded priors")
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--res-scale", type=float, default=0.5)
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    scene = args.scene or args.out / "bunny"
    if not scene.exists():
        subprocess.run(["sugar2d-synth", str(scene), "--priors", "degraded"], check=True)
    results = {}
    for name in args.configs:
        config, seconds = train(scene, args.out, name, args.iterations, args.res_scale)
        results[name] = {"train_seconds": round(seconds, 1), **views_errors(config, scene),
                         **mesh_figures(config.parent / "stage1_mesh.ply", scene)}
        print(name, json.dumps(results[name]), flush=True)
    meta = {"iterations": args.iterations, "res_scale": args.res_scale, "threads": os.environ.get("OMP_NUM_THREADS"),
            "python": sys.version.split()[0]}
    (args.out / "results.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    print("| config | depth abs | depth rel | normal mean (deg) | normal median | coverage | surfels | train s |"
          " mesh Chamfer | F@1% | F@0.5% | NC |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        mesh = (f"{r['mesh_chamfer']:.5f} | {r['mesh_f1']:.3f} | {r['mesh_f0_5']:.3f} | {r['mesh_nc']:.3f}"
                if r.get("mesh_chamfer") is not None else "- | - | - | -")
        print(f"| {name} | {r['depth_abs']:.4f} | {r['depth_rel']:.4f} | {r['normal_deg']:.2f} | "
              f"{r['normal_median_deg']:.2f} | {r['coverage']:.3f} | {r['surfels']} | {r['train_seconds']} | {mesh} |")


if __name__ == "__main__":
    main()

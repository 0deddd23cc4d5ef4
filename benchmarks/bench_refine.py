"""Stage 2 on a finished stage-1 run of a sugar2d-synth scene: refined mesh vs the stage-1 mesh (CPU).

Runs `ns-train sugar2d-refine --pipeline.model.stage1-run RUN` (decimated to `--faces` triangles,
`--iterations` steps at `--res-scale`), then evaluates with `sugar2d-eval mesh --scene SCENE` (on a
scene with a ground: the object crop, the ground's flatness; always the signed offset): the stage-1
mesh as written, the decimated mesh stage 2 starts from (its step-0 state, written as
OUT/stage2_start.ply), and the refined mesh.

  python benchmarks/bench_refine.py --stage1 outputs/bench_stage1/sugar2d-stage1/sugar2d/run \
      --scene outputs/bench_stage1/bunny --faces 20000 --iterations 600 --res-scale 0.5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import open3d as o3d


def figures(mesh: Path, triangles: int, scene: Path, out: Path, res_scale: float) -> dict:
    """`sugar2d-eval mesh` of `mesh` (`triangles` faces) against the scene's GT (its JSON; the offset
    in stage 2's training pixels)."""
    subprocess.run(["sugar2d-eval", "mesh", "--gt", str(scene / "gt_mesh.ply"), "--pred", str(mesh), "--scene", str(scene),
                    "--res-scale", str(res_scale), "--json", str(out)], check=True, stdout=subprocess.DEVNULL)
    return {"triangles": triangles, **json.loads(out.read_text())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage1", type=Path, required=True)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_refine"))
    ap.add_argument("--faces", type=int, default=20000, help="decimate to this many faces first (0 = keep the mesh)")
    ap.add_argument("--iterations", type=int, default=600)
    ap.add_argument("--res-scale", type=float, default=0.5)
    ap.add_argument("--extra-args", default="", help="more ns-train flags, one string")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    cmd = ["ns-train", "sugar2d-refine", "--data", str(args.scene), "--output-dir", str(args.out), "--timestamp", "run",
           "--vis", "tensorboard", "--max-num-iterations", str(args.iterations), "--steps-per-eval-image",
           str(10 * args.iterations), "--steps-per-save", str(args.iterations),
           "--pipeline.datamanager.camera-res-scale-factor", str(args.res_scale),
           "--pipeline.model.stage1-run", str(args.stage1), "--pipeline.model.target-faces", str(args.faces),
           *args.extra_args.split()]
    t0 = time.time()
    with open(args.out / "refine.log", "w") as log:
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT)
    seconds = time.time() - t0
    stage1 = o3d.io.read_triangle_mesh(str(args.stage1 / "stage1_mesh.ply"))
    start = o3d.geometry.TriangleMesh(stage1)  # what stage 2 starts from (refine/model.py: load_stage1_mesh)
    if 0 < args.faces < len(stage1.triangles):
        start = start.simplify_quadric_decimation(target_number_of_triangles=args.faces)
    start.remove_degenerate_triangles()
    start.remove_unreferenced_vertices()
    o3d.io.write_triangle_mesh(str(args.out / "stage2_start.ply"), start)
    refined = args.out / args.scene.name / "sugar2d-refine" / "run" / "refined_mesh.ply"
    result = {"refine_seconds": round(seconds, 1), "faces": args.faces, "iterations": args.iterations,
              "res_scale": args.res_scale, "extra_args": args.extra_args,
              "stage1": figures(args.stage1 / "stage1_mesh.ply", len(stage1.triangles), args.scene,
                                args.out / "eval_stage1.json", args.res_scale),
              "stage2_start": figures(args.out / "stage2_start.ply", len(start.triangles), args.scene,
                                      args.out / "eval_start.json", args.res_scale),
              "refined": figures(refined, len(o3d.io.read_triangle_mesh(str(refined)).triangles), args.scene,
                                 args.out / "eval_refined.json", args.res_scale)}
    (args.out / "results.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()

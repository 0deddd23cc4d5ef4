"""The full method on a DTU-sized synthetic scene in one GPU run, timed per stage.

Needs a CUDA GPU and the full environment (nerfstudio). Steps: `sugar2d-synth` (49 views at
800x600 like DTU, monocular-like degraded priors), then `sugar2d-bench` with the method `sugar2d`
at its paper defaults (30k stage-1 and 8k refinement iterations unless --iterations/--refine-iterations),
which trains, exports and evaluates; the per-stage times come from RUN/stage_times.json (written
by the two-stage trainer). Prints one table and writes it as JSON.

    python benchmarks/bench_method_gpu.py --out outputs/bench_method_gpu
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_method_gpu"))
    ap.add_argument("--iterations", type=int, default=None, help="stage-1 iterations (default: 30k)")
    ap.add_argument("--refine-iterations", type=int, default=None, help="stage-2 iterations (default: 8k)")
    args = ap.parse_args()
    import torch

    if not torch.cuda.is_available():
        print("bench_method_gpu: needs a CUDA GPU", file=sys.stderr)
        return 2
    bin_dir = Path(sys.executable).parent
    scene = args.out / "dtu_like"
    if not scene.exists():
        subprocess.run([str(bin_dir / "sugar2d-synth"), str(scene), "--views", "49", "--width", "800", "--height", "600",
                        "--priors", "degraded"], check=True)
    cmd = [str(bin_dir / "sugar2d-bench"), "--scenes", str(scene), "--methods", "sugar2d", "--output", str(args.out)]
    if args.iterations:
        cmd += ["--max-num-iterations", str(args.iterations)]
    if args.refine_iterations:
        cmd += ["--refine-iterations", str(args.refine_iterations)]
    subprocess.run(cmd, check=True)
    result = json.loads((args.out / "runs" / scene.name / "sugar2d.result.json").read_text())
    run = Path(result["config"]).parents[2]  # RUN/stage2/sugar2d-refine/config.yml -> RUN
    stages = json.loads((run / "stage_times.json").read_text())
    rows = [("stage 1 training", stages["stage1_train_s"]), ("stage-1 mesh (TSDF)", stages["stage1_mesh_s"]),
            ("stage 2 refinement", stages["stage2_s"]), ("export", result["export_seconds"])]
    print(f"\n{torch.cuda.get_device_name()}: sugar2d on {scene.name} (49 views, 800x600)")
    print("| stage | seconds |\n|---|---|")
    for name, sec in rows:
        print(f"| {name} | {sec:.1f} |")
    print(f"| total ns-train | {result['train_seconds']:.1f} |")
    print(f"\nChamfer {result['chamfer']:.5f}, F@1% {result['fscore_1']:.3f}, PSNR {result['psnr']:.2f}, "
          f"{result['gaussians']} Gaussians")
    (args.out / "bench_method_gpu.json").write_text(json.dumps({"device": torch.cuda.get_device_name(), "stages": dict(rows),
                                                                 "result": result}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

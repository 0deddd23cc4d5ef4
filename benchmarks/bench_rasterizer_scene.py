"""Forward+backward time of a trained stage-1 run's surfels on its own training views.

The synthetic sphere of `bench_rasterizer.py` has surfels of one size on one surface; a trained run
has the ground, the sky side and the object, with the preset's filter and layered compositing. This
loads RUN/config.yml (nerfstudio's `eval_setup`, the run's last checkpoint) and times the model's
training render (`get_outputs` in training mode) and a backward of every output the losses read, on
`--views` training views, `--repeats` times each, in this process (`--threads` torch threads): wall
time of forward and backward, and the process's CPU time for both (steadier beside other jobs).
Usage:
    python benchmarks/bench_rasterizer_scene.py --load-config RUN/config.yml [--views 8] [--repeats 3]
        [--threads 2] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--load-config", type=Path, required=True)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    import torch
    from nerfstudio.utils.eval_utils import eval_setup

    torch.set_num_threads(args.threads)
    _, pipeline, _, step = eval_setup(args.load_config, test_mode="inference")
    model = pipeline.model
    model.train()
    cameras = pipeline.datamanager.train_dataset.cameras
    picks = torch.linspace(0, len(cameras) - 1, args.views).round().long().tolist()
    fwd, bwd, cpu = [], [], []
    for _ in range(args.repeats):
        for idx in picks:
            camera = cameras[idx:idx + 1]
            c0, t0 = time.process_time(), time.perf_counter()
            out = model.get_outputs(camera)
            t1 = time.perf_counter()
            loss = sum(out[k].float().mean() for k in ("rgb", "depth", "expected_depth", "distortion",
                                                       "normal_world", "depth_normal_world", "accumulation"))
            loss.backward()
            t2, c2 = time.perf_counter(), time.process_time()
            model.zero_grad(set_to_none=True)
            fwd.append(t1 - t0)
            bwd.append(t2 - t1)
            cpu.append(c2 - c0)
    report = {"config": str(args.load_config), "step": step, "surfels": int(model.gauss_params["means"].shape[0]),
              "views": picks, "threads": args.threads, "forward_median_s": statistics.median(fwd),
              "backward_median_s": statistics.median(bwd),
              "total_median_s": statistics.median(f + b for f, b in zip(fwd, bwd)),
              "cpu_median_s": statistics.median(cpu)}
    print(json.dumps(report))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()

"""One short GPU run that builds, checks and times the CUDA rasterizer (issue: CUDA kernels).

1. builds the CUDA extension (timed; cached afterwards),
2. runs the `gpu` parity tests (tests/test_rasterizer_cuda.py) and collects the worst errors,
3. times forward+backward of `rasterize_surfels(backend="cuda")` against gsplat 1.4.0's
   `rasterization_2dgs` on identical inputs at DTU size (800x600; 100k, 300k, 1M surfels):
   CUDA events, warm-up, median of many runs; ours also with layered compositing (layer_tolerance),
and prints one table (also written as JSON next to --out). gsplat missing or failing to build is
reported in the table, not fatal.

    python benchmarks/bench_rasterizer_gpu.py --out $OUT/bench_rasterizer_gpu.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def scene(n: int, seed: int = 0):
    """n surfels in a 2x2x2 box 2..4 in front of the camera, a few pixels wide at 800x600."""
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g) - 0.5) * 2.0
    means[:, 2] += 3.0
    quats = torch.randn(n, 4, generator=g)
    scales = 1.2 / math.sqrt(n) * (0.5 + torch.rand(n, 2, generator=g))
    opac = 0.05 + 0.9 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    return [t.cuda() for t in (means, quats, scales, opac, colors)]


def camera(width: int, height: int):
    K = torch.tensor([[0.9 * width, 0, width / 2], [0, 0.9 * width, height / 2], [0, 0, 1]], device="cuda")
    return torch.eye(4, device="cuda"), K


def time_fwd_bwd(step, warmup: int, iters: int) -> float:
    """Median milliseconds of step() (forward + backward) over `iters` runs, CUDA events."""
    for _ in range(warmup):
        step()
    torch.cuda.synchronize()
    times = []
    for _ in range(iters):
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        step()
        end.record()
        torch.cuda.synchronize()
        times.append(start.elapsed_time(end))
    return statistics.median(times)


def ours_step(inputs, viewmat, K, width, height, layer_tolerance=0.0):
    from rasterizer_cuda import rasterize_surfels

    leaves = [t.requires_grad_(True) for t in inputs]

    def step():
        for t in leaves:
            t.grad = None
        out = rasterize_surfels(*leaves, viewmat, K, width, height, near=0.2, far=100.0, backend="cuda",
                                layer_tolerance=layer_tolerance)
        loss = out.rgb.sum() + out.depth_expected.sum() + out.normal.sum() + out.distortion.sum() + out.alpha.sum()
        loss.backward()

    return step


def gsplat_step(inputs, viewmat, K, width, height):
    from gsplat.rendering import rasterization_2dgs

    means, quats, scales2, opac, colors = inputs
    scales = torch.cat([scales2, torch.full_like(scales2[:, :1], 1e-6)], dim=1)  # gsplat's 2DGS takes [N,3]
    leaves = [t.detach().clone().requires_grad_(True) for t in (means, quats, scales, opac, colors)]

    def step():
        for t in leaves:
            t.grad = None
        colors_, alphas, normals, _surf, distort, _median, _ = rasterization_2dgs(
            *leaves, viewmat[None], K[None], width, height, near_plane=0.2, far_plane=100.0,
            render_mode="RGB+ED", distloss=True)
        loss = colors_.sum() + alphas.sum() + normals.sum() + distort.sum()
        loss.backward()

    return step


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "bench_rasterizer_gpu.json")
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 300_000, 1_000_000])
    parser.add_argument("--width", type=int, default=800)
    parser.add_argument("--height", type=int, default=600)
    parser.add_argument("--iters", type=int, default=30)
    parser.add_argument("--skip-tests", action="store_true")
    args = parser.parse_args()
    if not torch.cuda.is_available():
        print("bench_rasterizer_gpu: no CUDA device", file=sys.stderr)
        return 2
    report = {"device": torch.cuda.get_device_name(), "torch": torch.__version__, "cuda": torch.version.cuda,
              "date": time.strftime("%Y-%m-%d"), "width": args.width, "height": args.height}
    from rasterizer_cuda.build import load

    t0 = time.time()
    load("cuda")
    report["build_s"] = round(time.time() - t0, 1)
    print(f"build: {report['build_s']} s", flush=True)

    if not args.skip_tests:
        parity = args.out.with_name(args.out.stem + "_parity.json")
        env = {**os.environ, "R2D_PARITY_REPORT": str(parity)}
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "gpu", "tests/test_rasterizer_cuda.py"],
                              cwd=ROOT, env=env, capture_output=True, text=True)
        print(proc.stdout[-4000:], proc.stderr[-2000:], flush=True)
        report["parity_tests_rc"] = proc.returncode
        report["parity_worst"] = json.loads(parity.read_text()) if parity.is_file() else {}

    try:
        import gsplat

        report["gsplat"] = gsplat.__version__
    except ImportError as exc:
        report["gsplat"] = f"not importable: {exc}"
    rows = []
    for n in args.sizes:
        inputs = scene(n)
        viewmat, K = camera(args.width, args.height)
        row = {"surfels": n, "ours_ms": time_fwd_bwd(ours_step(inputs, viewmat, K, args.width, args.height), 5, args.iters),
               "ours_layered_ms": time_fwd_bwd(ours_step(inputs, viewmat, K, args.width, args.height, 0.007), 5,
                                               args.iters)}
        if not report["gsplat"].startswith("not"):
            try:
                row["gsplat_ms"] = time_fwd_bwd(gsplat_step(inputs, viewmat, K, args.width, args.height), 5, args.iters)
                row["speedup"] = row["gsplat_ms"] / row["ours_ms"]
            except Exception as exc:  # gsplat's JIT build or kernel failing is reported, not fatal
                row["gsplat_error"] = f"{type(exc).__name__}: {exc}"[:300]
        rows.append(row)
        print(row, flush=True)
    report["rows"] = rows
    print(f"\n{report['device']}, {args.width}x{args.height}, fwd+bwd median of {args.iters} (ms)")
    print("| surfels | ours | ours, layer_tolerance 0.007 | gsplat 2DGS | gsplat / ours |\n|---|---|---|---|---|")
    for r in rows:
        g = f"{r['gsplat_ms']:.2f}" if "gsplat_ms" in r else r.get("gsplat_error", report["gsplat"])
        s = f"{r['speedup']:.2f}x" if "speedup" in r else "-"
        print(f"| {r['surfels']:,} | {r['ours_ms']:.2f} | {r['ours_layered_ms']:.2f} | {g} | {s} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    return 0 if report.get("parity_tests_rc", 0) == 0 else 1


if __name__ == "__main__":
    sys.exit(main())

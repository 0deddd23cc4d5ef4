"""Forward+backward time and peak memory of the reference surfel rasterizer on this machine.

Surfels on a unit sphere seen from distance 3, every output in the loss. Each configuration runs
in a fresh subprocess so that peak RSS is its own. Usage:
    python benchmarks/bench_rasterizer.py [--repeats 5] [--threads 2] [--backend torch|host]
        [--layer-tolerance T]   (T > 0: layered compositing, `rasterize_surfels(layer_tolerance=T)`)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CASES = [(5000, 96, 72), (20000, 128, 128), (50000, 160, 120), (100000, 320, 240)]

CHILD = r"""
import json, resource, statistics, sys, time, torch
n, w, h, repeats, threads = map(int, sys.argv[1:6])
backend, tol = sys.argv[6], float(sys.argv[7])
torch.set_num_threads(threads)
from rasterizer_cuda import rasterize_surfels
g = torch.Generator().manual_seed(0)
p = torch.randn(n, 3, generator=g); p = p / p.norm(dim=1, keepdim=True)
z = torch.tensor([0.0, 0.0, 1.0]).expand_as(p)
axis = torch.linalg.cross(z, p); s = axis.norm(dim=1, keepdim=True)
ang = torch.atan2(s, p[:, 2:3]); axis = axis / s.clamp_min(1e-9)
quats = torch.cat([torch.cos(ang / 2), axis * torch.sin(ang / 2)], 1).requires_grad_()
means = p.clone().requires_grad_()
scales = torch.full((n, 2), 2.5 / n ** 0.5).requires_grad_()
opac = torch.full((n,), 0.7).requires_grad_()
colors = torch.rand(n, 3, generator=g).requires_grad_()
view = torch.eye(4); view[2, 3] = 3.0
f = 1.2 * w
K = torch.tensor([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
times = []
for it in range(repeats + 2):
    t0 = time.perf_counter()
    r = rasterize_surfels(means, quats, scales, opac, colors, view, K, w, h, backend=backend, layer_tolerance=tol)
    loss = r.rgb.sum() + r.normal.sum() + r.depth_median.sum() + r.depth_expected.sum() + r.distortion.sum()
    loss.backward()
    if it >= 2:
        times.append(time.perf_counter() - t0)
print(json.dumps({"n": n, "w": w, "h": h, "median_s": statistics.median(times), "min_s": min(times),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--backend", choices=["torch", "host"], default="torch")
    ap.add_argument("--layer-tolerance", type=float, default=0.0, help="> 0: layered compositing")
    args = ap.parse_args()
    print("| surfels | image | fwd+bwd median (s) | min (s) | peak RSS (MB) |")
    print("|---|---|---|---|---|")
    for n, w, h in CASES:
        out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(w), str(h), str(args.repeats), str(args.threads),
                              args.backend, str(args.layer_tolerance)],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"| {n} | {w}x{h} | {r['median_s']:.3f} | {r['min_s']:.3f} | {r['peak_rss_mb']:.0f} |", flush=True)


if __name__ == "__main__":
    main()

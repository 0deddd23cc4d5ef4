"""Why densification runs away without 2DGS's screen filter: the densification statistic per surfel size.

Random surfels of many sizes (a few pixels down to a hundredth of one) in front of one camera, an L1
loss against a random image; the screen-space gradient of the ray-splat branch (`means2d.grad`, 2DGS's
densification statistic) per bin of the surfel's screen size, with 2DGS's filter and without it.
Also the two per-surfel corrections tried for the unfiltered rendering: a gate at the filter size
(zero below a largest screen std of 1/sqrt(2) px, where 2DGS's filter wins at every pixel) and the
share of the surfel's Gaussian mass where 2DGS's ray-splat branch would win.

    python benchmarks/diag_densify_gradient.py [--surfels 20000] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import math

import torch

from rasterizer_cuda import rasterize_surfels
from rasterizer_cuda.reference.surfel_math import projected_center, surfel_transform

BINS = [(0.0, 0.3), (0.3, 0.5), (0.5, 0.65), (0.65, 0.75), (0.75, 0.9), (0.9, 1.2), (1.2, 3.0)]
FILTER_STD = math.sqrt(0.5)  # 2DGS's filter exp(-|d|²) as a Gaussian: std 1/√2 px


def screen_stds(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Largest and smallest screen-space std (px) of each surfel: singular values of J = d(pixel)/d(u, v)."""
    xc, yc = projected_center(T)
    w = T[:, 2, 2]
    J = torch.stack([(T[:, 0, 0] - xc * T[:, 2, 0]) / w, (T[:, 0, 1] - xc * T[:, 2, 1]) / w,
                     (T[:, 1, 0] - yc * T[:, 2, 0]) / w, (T[:, 1, 1] - yc * T[:, 2, 1]) / w], -1).reshape(-1, 2, 2)
    ev = torch.linalg.eigvalsh(J @ J.transpose(1, 2))
    return ev[:, 1].clamp_min(0).sqrt(), ev[:, 0].clamp_min(0).sqrt()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--surfels", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    g = torch.Generator().manual_seed(args.seed)
    n, w, h = args.surfels, 200, 150
    means = (torch.rand(n, 3, generator=g) - 0.5) * 2
    means[:, 2] += 3
    quats = torch.randn(n, 4, generator=g)
    scales = torch.exp(torch.empty(n, 2).uniform_(math.log(5e-4), math.log(2e-2), generator=g))
    opac = 0.2 + 0.7 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    K = torch.tensor([[180.0, 0, 100], [0, 180.0, 75], [0, 0, 1]])
    view = torch.eye(4)
    target = torch.rand(h, w, 3, generator=g)
    grads = {}
    for lowpass in ("2dgs", "none"):
        out = rasterize_surfels(means, quats, scales, opac, colors, view, K, w, h, near=0.2, far=100.0, lowpass=lowpass)
        (out.rgb - target).abs().sum().backward()
        grads[lowpass] = (out.means2d.grad.norm(dim=-1), out.radii > 0)
    T, _ = surfel_transform(means, quats, scales, view, K)
    s_max, s_min = screen_stds(T)
    geo = (s_max * s_min).sqrt()
    gate = (s_max >= FILTER_STD).float()
    # share of the Gaussian where 2DGS's ray-splat branch wins (u²+v² <= 2|d|²): all of it when both
    # stds reach the filter's, none when neither does, else the angular share (2/π) atan(k)
    k = ((2 * s_max**2 - 1).clamp_min(0) / (1 - 2 * s_min**2).clamp_min(1e-12)).sqrt()
    share = torch.where(s_min >= FILTER_STD, torch.ones_like(k), (2 / math.pi) * torch.atan(k) * gate)
    (g2, v2), (gn, vn) = grads["2dgs"], grads["none"]
    rows = []
    for lo, hi in BINS:
        m = v2 & vn & (geo >= lo) & (geo < hi)
        if m.sum() == 0:
            continue
        rows.append({"screen_std_px": [lo, hi], "surfels": int(m.sum()),
                     "zero_under_2dgs": round(float((g2[m] == 0).float().mean()), 3),
                     "grad_2dgs": round(float(g2[m].mean()), 4), "grad_none": round(float(gn[m].mean()), 4),
                     "grad_none_gated": round(float((gn * gate)[m].mean()), 4),
                     "grad_none_share": round(float((gn * share)[m].mean()), 4)})
    below = v2 & (s_max < FILTER_STD)
    print(json.dumps({"max_grad_2dgs_below_filter": float(g2[below].max()) if below.any() else None,
                      "surfels_below_filter": int(below.sum()), "bins": rows}, indent=1))


if __name__ == "__main__":
    main()

"""Where the inward surface offset of 2DGS comes from: surfels fitted to photos of a sphere (CPU).

A controlled experiment without priors, densification, SfM or a mesh: a unit sphere with a
procedural texture, seen by `--views` cameras on a sphere of radius 3, photographed analytically
(ray-sphere intersection, `--supersample`² samples per pixel, or 1 = point sampled). Surfels start
exactly on the sphere (Fibonacci points, radial normals, the colour under them) and are fitted with
Adam to the photos (L1, optionally + D-SSIM), one random view per step, the background composited
by the photos' coverage (random colour per step, or fixed black). Nothing but the photometric loss
moves them, so any offset they take is the renderer's/loss's. Options: the surfel filter
(`--lowpass 2dgs coverage none`), layered compositing (`--layer-px N`, rasterize_surfels
layer_tolerance = N / f, around the nearest surfel or the median depth as `--layer-anchor` says),
the centres' Adam rate (`--position-lr`); `--landscape` skips training and scores the start scaled
radially.

Reported per run (in training pixels at the front of the sphere, distance 2, negative = inside):
- the surfels' radial offset, median over surfels with opacity > 0.1;
- the rendered median depth and expected depth, as a radial offset at covered pixels, per bin of
  cos(view, normal);
- the rendered silhouette: (alpha >= 0.5 area - photo coverage >= 0.5 area) / perimeter, px;
- the surfels' median std sigma (geometric mean of the two axes) and sigma² / 2R, the height of a
  tangent disk of that size above the sphere (R = 1), both in px.

  python benchmarks/diag_surface_bias.py --width 64 --lowpass 2dgs coverage none --steps 600 [--layer-px 3]
  python benchmarks/diag_surface_bias.py --width 64 --landscape [--layer-px 3]
  python benchmarks/diag_surface_bias.py --width 32 --surfels 1500 --lowpass none --layer-px 6 --layer-anchor median
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import torch
import torch.nn.functional as F

from rasterizer_cuda.api import normal_from_depth, rasterize_surfels
from rasterizer_cuda.reference.common import SH_C0
from sugar2d_method.stage1.init import quats_from_normals
from sugar2d_method.stage1.losses import depth_normal_loss, distortion_loss

COS_BINS = (0.0, 0.25, 0.5, 0.75, 1.0001)


def fibonacci(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


def texture(p: torch.Tensor) -> torch.Tensor:
    """Procedural colour of a sphere point [...,3] -> [...,3] in [0,1] (several frequencies)."""
    a = torch.sin(7 * p[..., 0] + 3 * p[..., 1]) * torch.sin(9 * p[..., 2] - 2 * p[..., 0])
    b = torch.sin(13 * p[..., 1] + 5 * p[..., 2])
    return torch.stack([0.5 + 0.4 * a, 0.5 + 0.3 * b, 0.5 + 0.2 * a * b], -1).clamp(0, 1)


def look_at(eye: np.ndarray) -> np.ndarray:
    """World-to-camera (OpenCV) of a camera at `eye` looking at the origin."""
    f = -eye / np.linalg.norm(eye)
    up = np.array([0, 0, 1.0]) if abs(f[2]) < 0.95 else np.array([1.0, 0, 0])
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f])  # rows: camera x, y (down), z (forward)
    w2c = np.eye(4)
    w2c[:3, :3] = R
    w2c[:3, 3] = -R @ eye
    return w2c


def photograph(w2c: torch.Tensor, K: torch.Tensor, w: int, h: int, ss: int) -> dict:
    """Analytic photo: colour [H,W,3] (premultiplied by coverage), coverage [H,W], depth/cos at centres."""
    R, t = w2c[:3, :3], w2c[:3, 3]
    eye = -R.T @ t
    offs = (torch.arange(ss, dtype=torch.float64) + 0.5) / ss
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")

    def cast(px, py):
        d_cam = torch.stack([(px - K[0, 2]) / K[0, 0], (py - K[1, 2]) / K[1, 1], torch.ones_like(px)], -1)
        d = d_cam @ R  # world direction (unnormalised, z_cam = 1)
        a = (d * d).sum(-1)
        b = 2 * (d * eye).sum(-1)
        c = (eye * eye).sum() - 1.0
        disc = b * b - 4 * a * c
        hit = disc > 0
        s = (-b - disc.clamp_min(0).sqrt()) / (2 * a)  # = camera z of the hit
        p = eye + s[..., None] * d
        return hit, s, p, d

    col = torch.zeros(h, w, 3, dtype=torch.float64)
    cov = torch.zeros(h, w, dtype=torch.float64)
    for oy in offs:
        for ox in offs:
            hit, _, p, _ = cast(xs + ox, ys + oy)
            col += hit[..., None] * texture(p)
            cov += hit
    hit, z, p, d = cast(xs + 0.5, ys + 0.5)
    cos = (-(F.normalize(d, dim=-1) * p).sum(-1)).clamp(0, 1)
    return {"rgb": col / ss**2, "cov": cov / ss**2, "hit": hit, "z": torch.where(hit, z, torch.zeros_like(z)), "cos": cos, "dir": d}


def ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean SSIM of [H,W,3] images (11x11 Gaussian window, sigma 1.5)."""
    x, y = a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None]
    g = torch.exp(-((torch.arange(11, dtype=a.dtype) - 5) ** 2) / (2 * 1.5**2))
    g = (g / g.sum())
    win = (g[:, None] * g[None]).expand(3, 1, 11, 11)
    mu_x, mu_y = F.conv2d(x, win, groups=3), F.conv2d(y, win, groups=3)
    sxx = F.conv2d(x * x, win, groups=3) - mu_x**2
    syy = F.conv2d(y * y, win, groups=3) - mu_y**2
    sxy = F.conv2d(x * y, win, groups=3) - mu_x * mu_y
    c1, c2 = 0.01**2, 0.03**2
    return (((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))).mean()


def run(args: argparse.Namespace, lowpass: str) -> dict:
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    w, h = args.width, args.width * 3 // 4
    f = 1.2 * w
    K = torch.tensor([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]], dtype=torch.float64)
    pixel = 2.0 / f  # footprint of a pixel at the sphere's front (distance 2)
    cams = [torch.tensor(look_at(3.0 * e)) for e in fibonacci(args.views)]
    photos = [photograph(c, K, w, h, args.supersample) for c in cams]

    pts = fibonacci(args.surfels)
    spacing = math.sqrt(4 * math.pi / args.surfels)
    radius = np.ones(len(pts))
    if args.inner_surfels > 0:  # like prior-depth samples behind the surface: radial normals, the colour seen there
        lo, hi = args.inner_depth_px
        extra = fibonacci(args.inner_surfels)
        pts = np.concatenate([pts, extra])
        radius = np.concatenate([radius, 1.0 - rng.uniform(lo, hi, len(extra)) * pixel])
    n = len(pts)
    means = torch.tensor(pts * radius[:, None], dtype=torch.float32).requires_grad_()
    quats = torch.tensor(quats_from_normals(pts), dtype=torch.float32).requires_grad_()
    log_scales = torch.full((n, 2), math.log(0.6 * spacing), dtype=torch.float32).requires_grad_()
    logit_op = torch.full((n,), math.log(0.9 / 0.1), dtype=torch.float32).requires_grad_()
    colors = texture(torch.tensor(pts)).float().requires_grad_()
    groups = [{"params": [means], "lr": args.position_lr}, {"params": [quats], "lr": 1e-3},
              {"params": [log_scales], "lr": 5e-3}, {"params": [logit_op], "lr": 0.05}]
    sh_rest = None
    if args.sh_degree is None:
        groups.append({"params": [colors], "lr": 2.5e-3})
    else:  # stage 1's view-dependent colour: DC from the texture, higher bands from zero (3DGS rates)
        colors = ((colors.detach() - 0.5) / SH_C0).requires_grad_()
        sh_rest = torch.zeros(n, 15, 3, requires_grad=True)
        groups += [{"params": [colors], "lr": 2.5e-3}, {"params": [sh_rest], "lr": 2.5e-3 / 20}]
    opt = torch.optim.Adam(groups, eps=1e-15)

    def render(i: int, bg: torch.Tensor):
        col = colors if sh_rest is None else torch.cat([colors[:, None], sh_rest], dim=1)
        return rasterize_surfels(means, quats, log_scales.exp(), torch.sigmoid(logit_op), col, cams[i].float(),
                                 K.float(), w, h, sh_degree=args.sh_degree, background=bg, lowpass=lowpass, near=0.2,
                                 far=10.0, layer_tolerance=args.layer_px / f,
                                 layer_anchor=args.layer_anchor)

    if args.landscape:
        return landscape(args, photos, cams, K, w, h, pixel, means, quats, log_scales, logit_op, colors, lowpass)
    start = time.time()
    for step in range(args.steps):
        i = int(rng.integers(len(cams)))
        bg = torch.rand(3) if args.background == "random" else torch.zeros(3)
        ph = photos[i]
        target = (ph["rgb"] + (1 - ph["cov"][..., None]) * bg.double()).float()
        out = render(i, bg)
        loss = (out.rgb - target).abs().mean()
        if args.dssim > 0:
            loss = (1 - args.dssim) * loss + args.dssim * (1 - ssim(out.rgb, target))
        if args.distortion > 0:  # stage 1's Ld
            loss = loss + args.distortion * distortion_loss(out.distortion)
        if args.depth_normal > 0:  # stage 1's Lc on the median depth (depth_ratio 1)
            depth_normal = normal_from_depth(out.depth_median, cams[i].float(), K.float()) * out.alpha.detach()
            loss = loss + args.depth_normal * depth_normal_loss(out.normal, depth_normal)
        opt.zero_grad()
        loss.backward()
        last_reset = (step // args.opacity_reset_every) * args.opacity_reset_every if args.opacity_reset_every else 0
        if 0 < last_reset < args.opacity_reset_until and step - last_reset < args.reset_freeze_scales:
            log_scales.grad = None  # the scales held while the opacities regrow after a reset
        opt.step()
        if args.opacity_reset_every and (step + 1) % args.opacity_reset_every == 0 and step + 1 < args.opacity_reset_until:
            with torch.no_grad():  # 2DGS's opacity reset: min(opacity, 0.01), Adam moments zeroed
                logit_op.clamp_(max=math.log(0.01 / 0.99))
                for v in opt.state[logit_op].values():
                    if torch.is_tensor(v) and v.shape == logit_op.shape:
                        v.zero_()
    seconds = time.time() - start

    with torch.no_grad():
        op = torch.sigmoid(logit_op)
        keep = op > 0.1
        radial = (means.norm(dim=1) - 1.0)[keep] / pixel
        bins = {"median": [[] for _ in COS_BINS[1:]], "expected": [[] for _ in COS_BINS[1:]]}
        sil = []
        for i in range(len(cams)):
            ph = photos[i]
            out = render(i, torch.zeros(3))
            inside = ph["hit"] & (ph["cov"] > 0.999)
            R, t = cams[i][:3, :3], cams[i][:3, 3]
            eye = -R.T @ t
            for name, depth in (("median", out.depth_median), ("expected", out.depth_expected)):
                p = eye + depth[..., 0].double()[..., None] * ph["dir"]
                off = (p.norm(dim=-1) - 1.0) / pixel
                for b, (lo, hi) in enumerate(zip(COS_BINS[:-1], COS_BINS[1:])):
                    sel = inside & (ph["cos"] >= lo) & (ph["cos"] < hi) & (out.alpha[..., 0] > 0.5)
                    bins[name][b].append(off[sel])
            a_pred = (out.alpha[..., 0] >= 0.5).double().sum()
            mask = (ph["cov"] >= 0.5)
            a_true = mask.double().sum()
            edge = mask ^ F.max_pool2d(mask[None, None].double(), 3, 1, 1)[0, 0].bool()
            sil.append(float((a_pred - a_true) / edge.sum().clamp_min(1)))
    sigma2 = log_scales.detach().exp()[keep].prod(-1)  # the surfels' std², geometric mean of the axes
    result = {
        "lowpass": lowpass, "layer_px": args.layer_px, "layer_anchor": args.layer_anchor,
        "position_lr": args.position_lr, "width": w, "steps": args.steps, "supersample": args.supersample,
        "background": args.background, "dssim": args.dssim, "distortion": args.distortion,
        "depth_normal": args.depth_normal, "sh_degree": args.sh_degree, "pixel": pixel, "seconds": round(seconds, 1),
        "surfel_offset_px": round(float(radial.median()), 3), "surfels": args.surfels, "seed": args.seed, "inner_surfels": args.inner_surfels,
        "inner_depth_px": list(args.inner_depth_px), "opacity_reset_every": args.opacity_reset_every,
        "opacity_reset_until": args.opacity_reset_until,
        "reset_freeze_scales": args.reset_freeze_scales, "surfels_kept": int(keep.sum()), "views": args.views,
        "silhouette_px": round(float(np.median(sil)), 3),
        # the surfels started on the sphere alone, and what is left of those started inside
        "front_surfel_offset_px": round(float(((means.detach().norm(dim=1) - 1.0)[:args.surfels][keep[:args.surfels]] / pixel).median()), 3),
        "inner_kept": int(keep[args.surfels:].sum()), "inner_opacity_sum": round(float(op[args.surfels:].sum()), 1),
        # a flat surfel's colour drawn on its tangent plane appears shifted towards the limb as on a sphere
        # larger by sigma^2 / 2R (R = 1 here): the photometric fit's inward shift of a curved surface
        "surfel_sigma_px": round(float(sigma2.sqrt().median()) / pixel, 3),
        "sagitta_px": round(float(sigma2.median()) / 2 / pixel, 3),
    }
    for name in bins:
        result[f"{name}_depth_px"] = [round(float(torch.cat(b).median()), 3) if torch.cat(b).numel() else None
                                      for b in bins[name]]
    return result


def landscape(args, photos, cams, K, w, h, pixel, means, quats, log_scales, logit_op, colors, lowpass) -> dict:
    """L1 over all views of the start (surfels on the sphere) with the means scaled radially by
    1 + k pixel: per k, summed over the interior pixels (coverage 1, >= 2 px from the edge) and over
    the edge band (the rest of the pixels within 2 px of the edge); the argmin of each, in px."""
    ks = np.arange(-2.0, 2.01, 0.25)
    interior, band = np.zeros(len(ks)), np.zeros(len(ks))
    gen = torch.Generator().manual_seed(args.seed)
    bgs = [torch.rand(3, generator=gen) if args.background == "random" else torch.zeros(3) for _ in cams]
    with torch.no_grad():
        for i, (ph, cam) in enumerate(zip(photos, cams)):
            mask = (ph["cov"] > 0.999).double()[None, None]
            core = (-F.max_pool2d(-mask, 5, 1, 2))[0, 0] > 0.5
            near_edge = F.max_pool2d((ph["cov"] > 0).double()[None, None], 5, 1, 2)[0, 0].bool() & ~core
            target = (ph["rgb"] + (1 - ph["cov"][..., None]) * bgs[i].double()).float()
            for j, k in enumerate(ks):
                out = rasterize_surfels(means * (1 + k * pixel), quats, log_scales.exp(), torch.sigmoid(logit_op), colors,
                                        cam.float(), K.float(), w, h, background=bgs[i], lowpass=lowpass, near=0.2, far=10.0, layer_tolerance=args.layer_px / float(K[0, 0]),
                                        layer_anchor=args.layer_anchor)
                err = (out.rgb - target).abs().sum(-1)
                interior[j] += float(err[core].sum())
                band[j] += float(err[near_edge].sum())
    return {"lowpass": lowpass, "width": w, "supersample": args.supersample, "offsets_px": ks.tolist(),
            "argmin_interior_px": float(ks[interior.argmin()]), "argmin_band_px": float(ks[band.argmin()]),
            "argmin_all_px": float(ks[(interior + band).argmin()]),
            "interior": np.round(interior / interior.min(), 4).tolist(), "band": np.round(band / band.min(), 4).tolist()}


def plot(lines: list[dict], out: str) -> None:
    """Median-depth offset per cos(view, normal) bin, one line per (filter, layers) at each width."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    widths = sorted({r["width"] for r in lines})
    fig, axes = plt.subplots(1, len(widths), figsize=(5 * len(widths), 3.6), sharey=True, squeeze=False)
    centres = [(lo + hi) / 2 for lo, hi in zip(COS_BINS[:-1], COS_BINS[1:])]
    for ax, w in zip(axes[0], widths):
        for r in lines:
            if r["width"] == w:
                label = f"{r['lowpass']}, " + (f"layers {r['layer_px']:g} px" if r["layer_px"] else "sort order")
                ax.plot(centres, r["median_depth_px"], marker="o", label=f"{label} (surfels {r['surfel_offset_px']:+.2f})")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_title(f"sphere, {w}x{w * 3 // 4} px")
        ax.set_xlabel("cos(view, normal)")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("median-depth offset (training px, - = inside)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def parser() -> argparse.ArgumentParser:
    """The command line (tests/test_surface_bias.py runs `run` on a small version of it)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=96)
    ap.add_argument("--views", type=int, default=40)
    ap.add_argument("--surfels", type=int, default=6000)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--supersample", type=int, default=4)
    ap.add_argument("--background", choices=("random", "black"), default="random")
    ap.add_argument("--dssim", type=float, default=0.0)
    ap.add_argument("--distortion", type=float, default=0.0, help="stage 1's distortion weight (paper: 1000)")
    ap.add_argument("--depth-normal", type=float, default=0.0, help="stage 1's depth-normal weight (paper: 0.05)")
    ap.add_argument("--sh-degree", type=int, default=None, help="view-dependent SH colour of this degree (stage 1: 3)")
    ap.add_argument("--inner-surfels", type=int, default=0, help="extra surfels started inside the sphere")
    ap.add_argument("--inner-depth-px", type=float, nargs=2, default=(1.0, 10.0), metavar=("LO", "HI"),
                    help="their depth below the surface, uniform in [LO, HI] training px")
    ap.add_argument("--opacity-reset-every", type=int, default=0, help="2DGS's opacity reset every N steps (0 = none)")
    ap.add_argument("--opacity-reset-until", type=int, default=0, help="... before this step (2DGS: the end of densification)")
    ap.add_argument("--reset-freeze-scales", type=int, default=0, help="hold the scales this many steps after each reset")
    ap.add_argument("--lowpass", nargs="+", default=["2dgs", "coverage"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--layer-px", type=float, default=0.0, help="layered compositing this many pixel footprints deep (0 = sort order)")
    ap.add_argument("--layer-anchor", choices=("nearest", "median"), default="nearest", help="where a pixel's layer lies (stage 1's layer_anchor)")
    ap.add_argument("--position-lr", type=float, default=1.6e-4, help="Adam rate of the surfel centres (2DGS's initial rate)")
    ap.add_argument("--landscape", action="store_true", help="no training: the loss of the start scaled radially")
    ap.add_argument("--plot", nargs=2, metavar=("JSONL", "PNG"), help="no runs: plot the JSON lines of earlier runs")
    return ap


def main() -> None:
    args = parser().parse_args()
    if args.plot:
        rows = [json.loads(line) for line in open(args.plot[0]) if line.strip()]
        plot([r for r in rows if r["supersample"] == 4 and r["background"] == "random" and r["dssim"] == 0
              and r.get("surfels") == 6000 and r.get("views", 40) == 40], args.plot[1])
        return
    for lowpass in args.lowpass:
        print(json.dumps(run(args, lowpass)), flush=True)


if __name__ == "__main__":
    main()

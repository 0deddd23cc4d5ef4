"""Where stage 2's photometric loss puts the surface: the GT mesh of a sugar2d-synth scene pushed
along its vertex normals by each of `--offsets`, the bound Gaussians' appearance (colours, opacity,
scales, in-plane angle) fitted with the vertices frozen, then L1 per image region (CPU).

For each offset the appearance is fitted for `--steps` Adam steps (stage 2's learning rates, DC
colour only, random background composited by the masks, the pixels within `--band` of the mask's
edge left out as `mask-boundary-px`), then every training view is rendered over a fixed grey and
L1 is summed over three regions: the mask eroded by `--region` px ("interior": texture and internal
occlusions), the pixels within `--region` of the mask's edge ("silhouette") and the rest
("outside"). An unbiased photometric model has its interior minimum at offset 0; a minimum at a
negative offset means the loss itself prefers the surface inside the object.

Variants: `--strict-2d` (surfels, as `--pipeline.model.strict-2d`), `--antialiased` (3D Gaussians
with Mip-Splatting's opacity compensation), `--colours-only` (opacity 0.99 and the initial scales
and angles kept, only the colours fitted), `--subdivide N` (smaller triangles), `--layer-tolerance T`
(EWA surface splatting's fuzzy z-buffer, `rasterize_*(layer_tolerance=T)`, PyTorch reference).

  python benchmarks/diag_refine_landscape.py --scene outputs/bench_stage1/bunny --scale 0.3551313 \
      --out OUT/landscape.json [--offsets -0.006 -0.003 0 0.003] [--steps 400]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
from PIL import Image

from rasterizer_cuda.api import rasterize_gaussians, rasterize_surfels
from sugar2d_method.eval.oracle import frame_camera, load_transforms
from sugar2d_method.refine.binding import face_frames, initial_log_scales, vertex_normals
from sugar2d_method.refine.model import SH_C0, rotmat_to_quat
from sugar2d_method.stage1.background import mask_boundary_band


def load_views(scene: Path) -> list:
    meta = load_transforms(scene)
    views = []
    for frame in meta["frames"]:
        K, c2w = frame_camera(meta, frame)
        rgb = torch.as_tensor(np.asarray(Image.open(scene / frame["file_path"]).convert("RGB")), dtype=torch.float32) / 255
        mask = torch.as_tensor(np.asarray(Image.open(scene / frame["mask_path"])) >= 128)[..., None]
        views.append({"K": torch.as_tensor(K, dtype=torch.float32), "viewmat": torch.as_tensor(np.linalg.inv(c2w), dtype=torch.float32),
                      "rgb": rgb, "mask": mask, "w": rgb.shape[1], "h": rgb.shape[0]})
    return views


def render(v: torch.Tensor, faces: torch.Tensor, p: dict, view: dict, background: torch.Tensor,
           antialiased: bool = False, layer_tolerance: float = 0.0) -> torch.Tensor:
    """3D Gaussians (stage 2's default, optionally antialiased) or, with two scales, surfels (strict 2D)."""
    means, R = face_frames(v, faces, p["angles"])
    args = (means, rotmat_to_quat(R), torch.exp(p["scales"]), torch.sigmoid(p["opacities"])[:, 0], p["dc"],
            view["viewmat"], view["K"], view["w"], view["h"])
    if p["scales"].shape[1] == 2:
        return rasterize_surfels(*args, background=background, layer_tolerance=layer_tolerance).rgb
    return rasterize_gaussians(*args, background=background, antialiased=antialiased, layer_tolerance=layer_tolerance).rgb


def fit_and_score(v: torch.Tensor, faces: torch.Tensor, views: list, thickness: float, steps: int, seed: int,
                  strict_2d: bool, antialiased: bool, colours_only: bool,
                  layer_tolerance: float) -> dict:
    scales = initial_log_scales(v, faces, thickness)
    p = {"angles": torch.tensor([[1.0, 0.0]]).repeat(len(faces), 1), "scales": scales[:, :2] if strict_2d else scales,
         "dc": torch.full((len(faces), 3), 0.5),
         "opacities": torch.full((len(faces), 1), float(np.log(0.99 / 0.01) if colours_only else np.log(0.1 / 0.9)))}
    groups = [("angles", 1e-3), ("scales", 5e-3), ("dc", 2.5e-3 / SH_C0), ("opacities", 0.05)]
    groups = [(k, lr) for k, lr in groups if k == "dc" or not colours_only]
    for k, _ in groups:
        p[k].requires_grad_(True)
    opt = torch.optim.Adam([{"params": [p[k]], "lr": lr} for k, lr in groups], eps=1e-15)
    gen = torch.Generator().manual_seed(seed)
    for step in range(steps):
        view = views[int(torch.randint(len(views), (1,), generator=gen))]
        bg = torch.rand(3, generator=gen)
        target = torch.where(view["mask"], view["rgb"], bg)
        loss = ((render(v, faces, p, view, bg, antialiased, layer_tolerance) - target).abs() * view["keep"]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    sums = {"interior": 0.0, "silhouette": 0.0, "outside": 0.0}
    grey = torch.full((3,), 0.5)
    with torch.no_grad():
        for view in views:
            err = (render(v, faces, p, view, grey, antialiased, layer_tolerance) - torch.where(view["mask"], view["rgb"], grey)).abs().sum(-1, keepdim=True)
            edge = view["edge"]
            sums["interior"] += float(err[view["mask"] & ~edge].sum())
            sums["silhouette"] += float(err[edge].sum())
            sums["outside"] += float(err[~view["mask"] & ~edge].sum())
    return sums


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--scale", type=float, required=True, help="the run's dataparser scale (thickness 1e-3 is in its frame)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--offsets", type=float, nargs="+", default=[-0.006, -0.003, 0.0, 0.003])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--band", type=int, default=1)
    ap.add_argument("--region", type=int, default=3)
    ap.add_argument("--subdivide", type=int, default=1)
    ap.add_argument("--strict-2d", action="store_true", help="surfels on the triangles (rasterize_surfels)")
    ap.add_argument("--antialiased", action="store_true", help="3D Gaussians with Mip-Splatting's opacity compensation")
    ap.add_argument("--layer-tolerance", type=float, default=0.0, help="EWA surface splatting's fuzzy z-buffer (reference backend)")
    ap.add_argument("--colours-only", action="store_true", help="fit the colours only (opacity 0.99, initial scales and angles)")
    args = ap.parse_args()
    meta = load_transforms(args.scene)
    gt = o3d.io.read_triangle_mesh(str(args.scene / meta["sugar2d_synth"]["gt_mesh"]))
    gt = gt.subdivide_midpoint(args.subdivide) if args.subdivide > 0 else gt
    v0 = torch.as_tensor(np.asarray(gt.vertices), dtype=torch.float32)
    faces = torch.as_tensor(np.asarray(gt.triangles), dtype=torch.long)
    normals = vertex_normals(v0, faces)
    views = load_views(args.scene)
    for view in views:  # the loss's band and the scoring regions, once per view
        view["keep"] = ~mask_boundary_band(view["mask"], args.band)
        view["edge"] = mask_boundary_band(view["mask"], args.region)
    rows = []
    for off in args.offsets:
        row = {"offset": off, **fit_and_score(v0 + off * normals, faces, views, 1e-3 / args.scale, args.steps, seed=0,
                                              strict_2d=args.strict_2d, antialiased=args.antialiased,
                                              colours_only=args.colours_only, layer_tolerance=args.layer_tolerance)}
        print(json.dumps(row), flush=True)
        rows.append(row)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()

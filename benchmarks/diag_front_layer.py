"""What a front layer anchored at the nearest hit would hold on a trained run's object (CPU, no
training).

`composite_layered` with `layer_anchor` "nearest" averages the colour of the splats within
`layer_tolerance` of a pixel's nearest hit (alpha >= 1/255) and composites the rest behind in sort
order. This script renders training
views of a run with the PyTorch reference backend and, on the object's pixels (the scene's written
masks, eroded by 2 px), measures in pixel footprints at the pixel's depth (z / fx):
- how far the sort-order weight mass starts behind the nearest hit: the depth where the cumulative
  weight reaches 10% and 50% (the median depth), minus the nearest hit's;
- the nearest hit's alpha;
- the share of the sort-order weight lying more than N footprints behind the nearest hit, for each
  of `--depths` (what a front layer N deep leaves to sort-order blending), and the share lying more
  than N footprints from the sort-order median depth (what the "median" anchor leaves);
- the nearest hit and the 10% depth against the GT depth (negative = in front of the surface).

  python benchmarks/diag_front_layer.py --load-config RUN/config.yml --scene outputs/real/cow \
      [--views 8] [--depths 3 12 24 48] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from scipy.ndimage import binary_erosion

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rasterizer_cuda.reference.rasterize as ref_rasterize  # noqa: E402
from rasterizer_cuda.reference.composite import median_and_distortion, sort_order_weights  # noqa: E402
from sugar2d_method.eval.oracle import load_transforms  # noqa: E402
from trained_run import load_pipeline  # noqa: E402


class Recorder:
    """Per-pixel statistics of each composited tile chunk, assembled into [H,W,C] images."""

    def __init__(self, depths: list) -> None:
        self.depths = depths
        self.fx = 1.0
        self.chunks: list = []

    def stats(self, alpha: torch.Tensor, z: torch.Tensor, near: float, far: float) -> torch.Tensor:
        """[T,P,C]: z_near, alpha_near, z at 10% / 50% cumulative weight, total weight, then the
        weight share beyond each depth (footprints behind z_near), then outside each depth of the
        sort-order median."""
        hit = alpha > 0
        zi = torch.where(hit, z, torch.full_like(z, float("inf")))
        z_near, i_near = zi.min(dim=1)
        a_near = alpha.gather(1, i_near[:, None]).squeeze(1)
        w, t_excl, composited = sort_order_weights(alpha)
        median = median_and_distortion(alpha, z, w, t_excl, composited, near, far)[0]
        total = w.sum(1)
        order = torch.argsort(zi, dim=1)  # the lists are sorted by centre depth, not by hit depth
        cw = torch.cumsum(w.gather(1, order), dim=1) / total.clamp_min(1e-12)[:, None]
        zs = zi.gather(1, order)
        cols = [z_near, a_near]
        for q in (0.1, 0.5):
            k = (cw < q).sum(1, keepdim=True).clamp_max(z.shape[1] - 1)
            cols.append(zs.gather(1, k).squeeze(1))
        cols.append(total)
        foot = z_near / self.fx
        for d in self.depths:
            behind = hit & (z > (z_near + d * foot)[:, None])
            cols.append((w * behind).sum(1) / total.clamp_min(1e-12))
        for d in self.depths:
            outside = hit & ((z - median[:, None]).abs() > (d * median / self.fx)[:, None])
            cols.append((w * outside).sum(1) / total.clamp_min(1e-12))
        return torch.stack(cols, dim=-1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--load-config", type=Path, required=True)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--views", type=int, default=8, help="every len/N-th training view")
    ap.add_argument("--depths", type=float, nargs="+", default=[3, 12, 24, 48])
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    meta = load_transforms(a.scene)
    synth = meta["sugar2d_synth"]

    pipeline = load_pipeline(a.load_config)
    model = pipeline.model
    rec = Recorder(a.depths)
    original = ref_rasterize.composite_layered
    original_chunks = ref_rasterize.tile_chunks
    current: dict = {}

    def chunks(bins, n, budget):
        for tiles, lists in original_chunks(bins, n, budget):
            current["tiles"], current["bins"] = tiles, bins
            yield tiles, lists

    def layered(alpha, z, feats, near, far, tolerance, anchor="nearest"):
        rec.chunks.append((current["tiles"], current["bins"], rec.stats(alpha, z, near, far)))
        return original(alpha, z, feats, near, far, tolerance, anchor)

    ref_rasterize.composite_layered = layered
    ref_rasterize.tile_chunks = chunks
    import sugar2d_method.stage1.model as stage1_model
    raster = stage1_model.rasterize_surfels
    stage1_model.rasterize_surfels = lambda *args, **kw: raster(*args, **{**kw, "backend": "torch"})
    if model.config.layer_tolerance_px <= 0:
        raise SystemExit("the run does not composite in layers (layer_tolerance_px 0)")

    dataset = pipeline.datamanager.train_dataset
    scale = float(dataset._dataparser_outputs.dataparser_scale)
    cameras = dataset.cameras.to(pipeline.device)
    idxs = list(range(0, len(cameras), max(1, len(cameras) // a.views)))
    pooled: dict = {}
    for idx in idxs:
        rec.chunks.clear()
        rec.fx = float(cameras.fx[idx])
        with torch.no_grad():
            model.get_outputs_for_camera(cameras[idx : idx + 1])
        stem = Path(dataset.image_filenames[idx]).stem
        gt = np.load(a.scene / synth["gt_depth_dir"] / f"{stem}.npy")
        mask = binary_erosion(np.asarray(Image.open(a.scene / "masks" / f"{stem}.png")) >= 128, iterations=2)
        h, w = gt.shape
        ts = ref_rasterize.TILE_SIZE
        bins = rec.chunks[0][1]
        img = torch.zeros(bins.tiles_x * bins.tiles_y, ts * ts, rec.chunks[0][2].shape[-1])
        for tiles, _, s in rec.chunks:
            img[tiles] = s
        img = img.view(bins.tiles_y, bins.tiles_x, ts, ts, -1).permute(0, 2, 1, 3, 4)
        img = img.reshape(bins.tiles_y * ts, bins.tiles_x * ts, -1)[:h, :w].numpy()
        z_near = img[..., 0]
        sel = mask & (gt > 0) & np.isfinite(z_near) & (img[..., 4] > 0.5)
        foot = z_near[sel] / rec.fx
        g = gt[sel] * scale  # the model's frame
        vals = {
            "near_vs_gt_px": (z_near[sel] - g) / foot,
            "q10_vs_gt_px": (img[..., 2][sel] - g) / foot,
            "q10_behind_near_px": (img[..., 2][sel] - z_near[sel]) / foot,
            "median_behind_near_px": (img[..., 3][sel] - z_near[sel]) / foot,
            "alpha_near": img[..., 1][sel],
        }
        for k, d in enumerate(a.depths):
            vals[f"weight_beyond_{d:g}px"] = img[..., 5 + k][sel]
            vals[f"weight_off_median_{d:g}px"] = img[..., 5 + len(a.depths) + k][sel]
        for k, v in vals.items():
            pooled.setdefault(k, []).append(v)
        print(f"view {stem}: {int(sel.sum())} px", flush=True)
    out = {}
    for k, v in pooled.items():
        x = np.concatenate(v)
        out[k] = {"median": float(np.median(x)), "mean": float(x.mean()), "p10": float(np.percentile(x, 10)),
                  "p90": float(np.percentile(x, 90))}
        if k.startswith("weight_"):
            out[k]["pixels_over_10pct"] = float((x > 0.1).mean())
        if k.endswith("behind_near_px"):
            out[k]["pixels_over_3px"] = float((x > 3).mean())
            out[k]["pixels_over_12px"] = float((x > 12).mean())
        print(f"{k:>26}: " + " ".join(f"{n} {s:.3f}" for n, s in out[k].items()))
    if a.json:
        a.json.write_text(json.dumps({"run": str(a.load_config), "scene": str(a.scene), **out}) + "\n")


if __name__ == "__main__":
    main()

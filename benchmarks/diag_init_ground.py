"""How high above the true ground stage 1's photo-placed depth samples start, by the plane sweep's
match score (CPU, no training; a sugar2d-synth scene with a ground).

Draws the paper's centre-weighted samples (1000 per view, `stage1/init.py`) from every view's prior,
runs the photometric correction's plane sweep on them (`photometric_search`), and keeps the samples
whose GT point lies on the ground ring of `sugar2d-eval`'s flatness figure (`eval/object_crop.py`:
within 1% of the diagonal of the ground, between `RING` box half-diagonals from the object). Per
class (moved: mean NCC ≥ the threshold; kept at the prior depth: textured but below it, or without
texture or neighbours) and per NCC bin of the moved: the count, the rms / median / 90th percentile
of the height above the ground, the share more than 0.02 off (bins), and the class's share of the
summed squared height. With `--fill neighbours` the kept samples take the correction of the moved
samples beside them (`init-sweep-fill neighbours`, `stage1/init.py: neighbour_correction`). With
`--within-slab` the heights beyond `SLAB` of the diagonal are left out, as `sugar2d-eval`'s figure
leaves out the mesh there (their share is printed).

  python benchmarks/diag_init_ground.py --scene outputs/real/bunny [--fill prior|neighbours] [--within-slab]
      [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from diag_init_samples import scene_views
from sugar2d_method.eval.object_crop import RING, SLAB, ObjectRegion
from sugar2d_method.stage1 import init

NCC_BINS = (0.5, 0.6, 0.7, 0.8, 0.9, 1.01)
FAR = 0.02  # a sample this far from the ground plane (scene units) counts as off


def ring_samples(scene: Path, fill: str = "prior") -> tuple[np.ndarray, np.ndarray, float]:
    """(height above the ground after the sweep, mean NCC) of the samples whose GT point is on the ring,
    and the scene's diagonal."""
    meta = json.loads((scene / "transforms.json").read_text())
    region = ObjectRegion.from_meta(meta)
    if region is None:
        raise SystemExit(f"{scene}: transforms.json has no ground or object box (expected a sugar2d-synth scene with a ground)")
    centre = (region.box_min + region.box_max) / 2
    half = np.linalg.norm((region.box_max - region.box_min)[[0, 2]]) / 2
    views, gts, _ = scene_views(scene)
    rng = np.random.default_rng(0)
    heights, scores = [], []
    for i, view in enumerate(views):
        h, w = view.depth.shape
        rows, cols = init.sample_centre_pixels(w, h, 1000, view.depth > 0, rng)
        factor, ncc = init.photometric_search(views, i, rows, cols)
        prior, _ = init.backproject(view, rows, cols)
        camera = view.c2w[:3, 3]
        placed = np.where(ncc >= init.PH_MIN_NCC, factor, 1.0)
        if fill == "neighbours":
            kept = ncc < init.PH_MIN_NCC
            placed[kept] = init.neighbour_correction(view.depth, rows, cols, ~kept, factor)[kept]
        moved = camera + placed[:, None] * (prior - camera)
        gt = gts[i][rows, cols]
        truth = camera + (gt / view.depth[rows, cols])[:, None] * (prior - camera)
        on_ring = (gt > 0) & (np.abs(truth[:, 1] - region.ground_y) < 0.01 * region.diagonal)
        radius = np.linalg.norm((truth - centre)[:, [0, 2]], axis=1) / half
        on_ring &= (radius > RING[0]) & (radius < RING[1])
        heights.append(moved[on_ring, 1] - region.ground_y)
        scores.append(ncc[on_ring])
    return np.concatenate(heights), np.concatenate(scores), region.diagonal


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--fill", choices=("prior", "neighbours"), default="prior")
    ap.add_argument("--within-slab", action="store_true")
    a = ap.parse_args()
    height, ncc, diagonal = ring_samples(a.scene, a.fill)
    slab = (np.abs(height) <= SLAB * diagonal) | (not a.within_slab)
    if a.within_slab:
        print(f"beyond the flatness figure's slab ({SLAB} of the diagonal), left out: {np.mean(~slab) * 100:.2f}%")
    height, ncc = height[slab], ncc[slab]
    total = float(np.sum(height ** 2))
    moved = ncc >= init.PH_MIN_NCC
    groups = [("all", np.ones_like(moved)), ("moved", moved),
              ("kept: textured, NCC below the threshold", (ncc > -1) & ~moved), ("kept: no texture or neighbours", ncc <= -1)]
    groups += [(f"moved, NCC {lo:.1f}-{min(hi, 1.0):.1f}", moved & (ncc >= lo) & (ncc < hi)) for lo, hi in zip(NCC_BINS, NCC_BINS[1:])]
    rows = []
    for name, sel in groups:
        x = np.abs(height[sel])
        if not len(x):
            continue
        row = {"group": name, "samples": int(sel.sum()), "height_rms": float(np.sqrt(np.mean(x ** 2))),
               "height_median": float(np.median(x)), "height_p90": float(np.percentile(x, 90)),
               "off": float(np.mean(x > FAR)), "share_of_squared_height": float(np.sum(x ** 2) / total)}
        rows.append(row)
        print(f"{name:42s} n {row['samples']:6d} rms {row['height_rms']:.4f} median {row['height_median']:.4f} "
              f"p90 {row['height_p90']:.4f} >{FAR}: {row['off'] * 100:5.1f}%  share of h² {row['share_of_squared_height']:.2f}")
    if a.json:
        a.json.write_text(json.dumps({"scene": str(a.scene), "fill": a.fill, "within_slab": a.within_slab,
                                      "left_out": float(np.mean(~slab)),
                                      "groups": rows}, indent=1))


if __name__ == "__main__":
    main()

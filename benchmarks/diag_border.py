"""The lip at the edge of the seen ground: a trained run's views fused with border depth left out
(CPU, no training; a sugar2d-synth scene with a ground).

Renders the run's mesh-extraction views once (`mesh.extract.rendered_views`, full resolution) and
fuses them as the run's mesh settings do, with these variants of the border:
- as trained (no border check, whatever the run's `mesh.border`);
- `--bands PX`: every depth pixel within PX pixels of the image's edge left out (`--sides`: only on
  these edges, t/b/l/r);
- `--border F --min-views K`: the product's check (`mesh/border.py`: border depth that fewer than K
  views confirm left out, F the fraction of the image's shorter side).
Each fused mesh is scored as `sugar2d-eval mesh --scene` does (the object crop, the offset in pixel
footprints, the ground's height rms on the flatness ring), plus the share of the ring's squared
height held by its highest 1% (a lip or blobs: high; an evenly rough ground: about 5%).

  python benchmarks/diag_border.py --load-config RUN/config.yml --scene outputs/real/cow \\
      [--bands 8 16] [--sides tlr] [--border 0.08] [--min-views 3 5] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent))
from diag_outline import render_views  # noqa: E402
from sugar2d_method.eval.object_crop import (ObjectRegion, compare_in_region, object_centre, pixel_footprint,  # noqa: E402
                                             ring_heights)
from sugar2d_method.mesh.border import drop_unconfirmed_border  # noqa: E402
from trained_run import load_trained_scene  # noqa: E402


def top_share(height: np.ndarray, fraction: float = 0.01) -> float:
    """The share of sum(height²) held by the `fraction` of the samples farthest from the ground."""
    squared = np.sort(height ** 2)[::-1]
    return float(squared[:max(1, int(fraction * len(squared)))].sum() / max(squared.sum(), 1e-30))


def banded(views: list, px: int, sides: str) -> list:
    """The views with every depth pixel within `px` pixels of the given image edges set to 0."""
    out = []
    for depth, rgb, K, w2c in views:
        d = depth.copy()
        if px:
            for side, index in (("t", np.s_[:px]), ("b", np.s_[-px:]), ("l", np.s_[:, :px]), ("r", np.s_[:, -px:])):
                if side in sides:
                    d[index] = 0.0
        out.append((d, rgb, K, w2c))
    return out


def main() -> None:
    from dataclasses import replace

    from sugar2d_method.mesh.extract import fuse_and_clean, opencv_c2ws, tsdf_settings
    from sugar2d_method.mesh.io import mesh_to_original_frame
    from sugar2d_method.mesh.object_select import CaptureGeometry

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load-config", type=Path, required=True)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--bands", type=int, nargs="*", default=[], help="leave out every pixel within PX of the edge")
    ap.add_argument("--sides", default="tblr", help="the edges --bands applies to")
    ap.add_argument("--border", type=float, nargs="*", default=[], help="the product's check: fraction of the shorter side")
    ap.add_argument("--min-views", type=int, nargs="*", default=[5], help="... views that must agree (the view included)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    meta, synth, _, pipeline, transform, scale = load_trained_scene(a.load_config, a.scene)
    cameras = pipeline.datamanager.train_dataset.cameras.to(pipeline.device)
    cfg = replace(pipeline.model.config.mesh, border=None)  # the variants below decide the border
    settings = tsdf_settings(cameras, cfg)
    pipeline.model.eval()
    views = render_views(pipeline.model, cameras, cfg)
    region = ObjectRegion.from_meta(meta)
    gt_mesh = o3d.io.read_triangle_mesh(str(a.scene / synth["gt_mesh"]))
    geometry = CaptureGeometry.from_cameras(opencv_c2ws(cameras))
    pixel = pixel_footprint(meta, object_centre(region, np.asarray(gt_mesh.vertices)))
    variants = [("as trained", views)] + [(f"band {px} px ({a.sides})", banded(views, px, a.sides)) for px in a.bands]
    variants += [(f"border {f:g}, {k} views", drop_unconfirmed_border(views, f, k, settings.sdf_trunc))
                 for f in a.border for k in a.min_views]
    result = {}
    for name, source in variants:
        mesh = mesh_to_original_frame(fuse_and_clean(iter(source), settings, cfg, geometry), transform, scale)
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        metrics, flat = compare_in_region(np.asarray(gt_mesh.vertices), np.asarray(gt_mesh.triangles), v, f, region)
        d = metrics.as_dict()
        d.update(ground_rms=flat.rms, ground_top1_share=top_share(ring_heights(v, f, region)),
                 offset_px=metrics.signed_offset_median / pixel,
                 dropped=float(np.mean([(s[0] == 0).sum() - (o[0] == 0).sum() for s, o in zip(source, views)])
                               / np.mean([(o[0] > 0).sum() for o in views])))
        result[name] = d
        print(f"{name:>24}: dropped {d['dropped'] * 100:4.1f}% chamfer {d['chamfer']:.5f} acc {d['accuracy']:.5f} "
              f"comp {d['completeness']:.5f} F@1% {d['fscore_1']:.4f} F@0.5% {d['fscore_0_5']:.4f} offset {d['offset_px']:+.3f} px "
              f"ground {d['ground_rms']:.4f} (top 1%: {d['ground_top1_share']:.2f} of h²)", flush=True)
    if a.json:
        a.json.write_text(json.dumps({"scene": str(a.scene), "load_config": str(a.load_config), "variants": result}, indent=1))


if __name__ == "__main__":
    main()

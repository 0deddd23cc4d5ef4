"""Where a trained run's densification statistic lies against 2DGS's threshold, on the object and off it (CPU).

2DGS clones or splits a surfel when the mean over a densification window of its view-space gradient
norm reaches `density.grad_threshold`. This script recomputes that statistic for a trained run's
surfels over one pass over the training views (each view rendered as in training, the run's losses,
one backward each), without changing the surfels, and reports it per group of surfels of a
synthetic scene: the object (within 1% of the diagonal of the GT surface, above the ground), the
ground (within 1% of its plane) and the rest (sky, horizon, floaters); with the curvature weights of
`--pipeline.model.densify-weighting curvature` beside 2DGS's unweighted statistic.

  python benchmarks/diag_densify_statistic.py --scene SCENE RUN [--json OUT]

RUN is the folder holding the run's config.yml.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
from diag_surface_offset import _scene_frame

from sugar2d_method.eval.object_crop import ObjectRegion
from sugar2d_method.eval.oracle import load_transforms
from sugar2d_method.stage1.density import DensityStats, pixel_weights


def groups(run: Path, scene: Path, means: np.ndarray) -> dict:
    """Boolean masks [N] of the object's, the ground's and the other surfels (scene frame)."""
    meta = load_transforms(scene)
    gt = o3d.io.read_triangle_mesh(str(scene / meta["sugar2d_synth"]["gt_mesh"]))
    gv = np.asarray(gt.vertices)
    diagonal = float(np.linalg.norm(gv.max(0) - gv.min(0)))
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(gt))
    xyz = _scene_frame(run, means)
    sdf = rc.compute_signed_distance(o3d.core.Tensor(xyz.astype(np.float32))).numpy()
    region = ObjectRegion.from_meta(meta)
    ground_y = region.ground_y if region is not None else None
    obj = np.abs(sdf) < 0.01 * diagonal
    ground = np.zeros(len(xyz), dtype=bool)
    if ground_y is not None:
        obj &= xyz[:, 1] > ground_y + 0.02 * diagonal
        ground = (np.abs(xyz[:, 1] - ground_y) < 0.01 * diagonal) & ~obj
    return {"object": obj, "ground": ground, "other": ~obj & ~ground}


def statistic(pipeline) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean view-space gradient norm [N] over one pass over the training views, unweighted and
    curvature-weighted."""
    model = pipeline.model
    model.train()
    model.configure_schedule(1000)
    model.step = 0
    data = pipeline.datamanager
    cameras = data.train_dataset.cameras.to(model.device)
    plain, weighted = DensityStats(model.num_points), DensityStats(model.num_points)
    for idx, cached in enumerate(data.cached_train):
        batch = {**cached, "image_idx": idx}
        model.zero_grad(set_to_none=True)
        outputs = model.get_outputs(cameras[idx : idx + 1])
        sum(model.get_loss_dict(outputs, batch).values()).backward()
        means2d, radii, width, height = model._last_render
        viewmat, K = model._last_view
        with torch.no_grad():
            w = pixel_weights(model._curvature_maps_of(batch)[1], model.gauss_params["means"].detach(), viewmat, K)
            plain.accumulate(means2d.grad, radii, width, height)
            weighted.accumulate(means2d.grad, radii, width, height, w)
    return plain.mean("grad_sum"), weighted.mean("grad_sum")


def main() -> None:
    from nerfstudio.utils.eval_utils import eval_setup

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    _, pipeline, _, _ = eval_setup(args.run / "config.yml", test_mode="test")
    threshold = pipeline.model.config.density.grad_threshold
    plain, weighted = statistic(pipeline)
    opacity = torch.sigmoid(pipeline.model.gauss_params["opacities"].detach()[:, 0]).numpy()
    masks = groups(args.run, args.scene, pipeline.model.gauss_params["means"].detach().numpy())
    rows = {}
    for name, mask in masks.items():
        mask = mask & (opacity > 0.3)
        row = {"surfels": int(mask.sum())}
        for label, stat in (("gradient", plain.numpy()), ("curvature", weighted.numpy())):
            s = stat[mask] / threshold
            row[label] = {"median_over_threshold": float(np.median(s)), "p90_over_threshold": float(np.percentile(s, 90)),
                          "above": int((s >= 1).sum())}
        rows[name] = row
        print(name, json.dumps(row))
    if args.json:
        args.json.write_text(json.dumps({"run": str(args.run), "groups": rows}, indent=1))


if __name__ == "__main__":
    main()

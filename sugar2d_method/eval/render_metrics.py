"""Geometry of rendered views against a synthetic scene's exact GT maps (held-out views).

Per eval view: the model's median depth and rendered normal against `gt/depth` and `gt/normal`, on
the GT object pixels. Depth error is |d - d_gt| in the scene's own units (nerfstudio's scale undone),
also relative to d_gt; the normal error is the angle between unit normals, both in the camera frame
(invariant to nerfstudio's re-orientation). Object pixels the model leaves empty (alpha < 0.5) count
in `coverage` only, not in the errors.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from sugar2d_method.eval.oracle import frame_camera, load_transforms
from sugar2d_method.stage1.model import _view_matrices


@dataclass
class ViewGeometryErrors:
    depth_abs: float  # mean |median depth - GT depth| (scene units)
    depth_rel: float  # mean |median depth - GT depth| / GT depth
    normal_deg: float  # mean angle between rendered and GT normals (degrees)
    normal_median_deg: float  # median of that angle
    coverage: float  # fraction of GT object pixels with rendered alpha >= 0.5
    views: int

    def as_dict(self) -> dict:
        return asdict(self)


@torch.no_grad()
def geometry_errors(pipeline, scene: Path) -> ViewGeometryErrors:
    """Errors over the eval split of `pipeline` (a loaded nerfstudio pipeline) on sugar2d-synth `scene`."""
    scene = Path(scene)
    meta = load_transforms(scene)
    synth = meta.get("sugar2d_synth")
    if not synth:
        raise ValueError(f"SCENE: {scene}/transforms.json has no sugar2d_synth block (no GT maps)")
    dataset = pipeline.datamanager.eval_dataset
    scale = float(dataset._dataparser_outputs.dataparser_scale)
    c2w_by_stem = {Path(f["file_path"]).stem: frame_camera(meta, f)[1] for f in meta["frames"]}
    d_abs, d_rel, angles, covered, total = [], [], [], 0, 0
    for idx, path in enumerate(dataset.image_filenames):
        stem = Path(path).stem
        gt_depth = np.load(scene / synth["gt_depth_dir"] / f"{stem}.npy")
        gt_normal_world = np.load(scene / synth["gt_normal_dir"] / f"{stem}.npy")
        camera = dataset.cameras[idx : idx + 1].to(pipeline.device)
        if (int(camera.width), int(camera.height)) != (gt_depth.shape[1], gt_depth.shape[0]):
            raise ValueError(f"{stem}: rendered at {int(camera.width)}x{int(camera.height)}, GT maps are "
                             f"{gt_depth.shape[1]}x{gt_depth.shape[0]} (evaluate at camera-res-scale-factor 1)")
        out = pipeline.model.get_outputs_for_camera(camera)
        _, rot_c2w, _, _, _ = _view_matrices(camera)
        alpha = out["accumulation"][..., 0].cpu().numpy()
        depth = out["depth"][..., 0].cpu().numpy() / scale
        normal_cam = (out["normal"] * 2 - 1).cpu() @ rot_c2w.cpu()
        normal_cam = normal_cam.numpy()
        gt_normal_cam = gt_normal_world @ c2w_by_stem[stem][:3, :3]  # scene frame -> this camera's frame
        obj = gt_depth > 0
        hit = obj & (alpha >= 0.5)
        total += int(obj.sum())
        covered += int(hit.sum())
        if hit.any():
            err = np.abs(depth[hit] - gt_depth[hit])
            d_abs.append(err)
            d_rel.append(err / gt_depth[hit])
            n = normal_cam[hit] / np.maximum(np.linalg.norm(normal_cam[hit], axis=-1, keepdims=True), 1e-12)
            cos = np.clip((n * gt_normal_cam[hit]).sum(-1), -1, 1)
            angles.append(np.degrees(np.arccos(cos)))
    if not angles:
        raise ValueError("no eval view shows any GT object pixel with rendered alpha >= 0.5")
    d_abs, d_rel, angles = np.concatenate(d_abs), np.concatenate(d_rel), np.concatenate(angles)
    return ViewGeometryErrors(depth_abs=float(d_abs.mean()), depth_rel=float(d_rel.mean()),
                              normal_deg=float(angles.mean()), normal_median_deg=float(np.median(angles)),
                              coverage=covered / max(total, 1), views=len(dataset.image_filenames))

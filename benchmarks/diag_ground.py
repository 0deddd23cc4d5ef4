"""Where a bumpy ground comes from: the rendered surface of a trained stage-1 run on the ground of a
sugar2d-synth scene with a ground plane (CPU, no training).

Per training view, on the ground pixels of the flatness ring (GT point on the plane, 1.25–2 object
half-widths from the object, as `sugar2d-eval mesh --scene`): the height above the true plane of the
point the run renders there (median depth, 2DGS's surface; and expected depth), its rms, the part a
7-pixel box blur removes (high-frequency bumps vs smooth warps), the angle of the rendered normal to
up, and the correlation of |height| with the photo's gradient magnitude (texture turned into
geometry). Rows are binned by the camera's elevation above the ground (grazing views first).

  python benchmarks/diag_ground.py --load-config RUN/config.yml --scene outputs/real/bunny [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sugar2d_method.eval.object_crop import RING, ObjectRegion  # noqa: E402
from sugar2d_method.eval.oracle import frame_camera, load_transforms  # noqa: E402
from trained_run import load_pipeline  # noqa: E402


def box_blur(x: np.ndarray, valid: np.ndarray, k: int = 7) -> np.ndarray:
    """Mean of `x` over the valid pixels of each k×k window."""
    t = torch.as_tensor(np.where(valid, x, 0.0))[None, None].double()
    w = torch.as_tensor(valid.astype(np.float64))[None, None]
    ker = torch.ones(1, 1, k, k, dtype=torch.float64)
    num = torch.nn.functional.conv2d(t, ker, padding=k // 2)
    den = torch.nn.functional.conv2d(w, ker, padding=k // 2)
    return (num / den.clamp_min(1e-9))[0, 0].numpy()


@torch.no_grad()
def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--load-config", type=Path, required=True)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    meta = load_transforms(a.scene)
    synth = meta["sugar2d_synth"]
    region = ObjectRegion.from_meta(meta)
    centre = (region.box_min + region.box_max) / 2
    half = float(np.linalg.norm((region.box_max - region.box_min)[[0, 2]])) / 2
    by_stem = {Path(f["file_path"]).stem: frame_camera(meta, f) for f in meta["frames"]}

    pipeline = load_pipeline(a.load_config)
    dataset = pipeline.datamanager.train_dataset
    scale = float(dataset._dataparser_outputs.dataparser_scale)
    up_ns = dataset._dataparser_outputs.dataparser_transform[:3, :3].numpy() @ np.array([0.0, 1.0, 0.0])
    rows = []
    for idx, path in enumerate(dataset.image_filenames):
        stem = Path(path).stem
        K, c2w = by_stem[stem]
        gt = np.load(a.scene / synth["gt_depth_dir"] / f"{stem}.npy")
        camera = dataset.cameras[idx : idx + 1].to(pipeline.device)
        out = pipeline.model.get_outputs_for_camera(camera)
        h, w = gt.shape
        ys, xs = np.mgrid[0:h, 0:w] + 0.5
        rays = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], -1)
        to_world = lambda z: (rays * z[..., None]) @ c2w[:3, :3].T + c2w[:3, 3]  # noqa: E731
        p_gt = to_world(gt)
        radial = np.linalg.norm((p_gt - centre)[..., [0, 2]], axis=-1)
        ground = (gt > 0) & (np.abs(p_gt[..., 1] - region.ground_y) < 1e-3) & (radial >= RING[0] * half) & (radial <= RING[1] * half)
        alpha = out["accumulation"][..., 0].cpu().numpy()
        ground &= alpha >= 0.5
        if ground.sum() < 50:
            continue
        image = np.asarray(pipeline.datamanager.cached_train[idx]["image"].cpu().numpy()[..., :3], dtype=np.float64)
        image = image / 255.0 if image.max() > 1.5 else image
        grey = image.mean(-1)
        grad = np.hypot(*np.gradient(grey))
        row = {"view": stem, "elevation_deg": float(np.degrees(np.arcsin((c2w[1, 3] - region.ground_y) /
                                                                           np.linalg.norm(c2w[:3, 3] - centre)))),
               "pixels": int(ground.sum())}
        for key in ("depth", "expected_depth"):
            height = to_world(out[key][..., 0].cpu().numpy() / scale)[..., 1] - region.ground_y
            smooth = box_blur(height, ground)
            hv, hp = height[ground], (height - smooth)[ground]
            row[f"{key}_rms"] = float(np.sqrt((hv ** 2).mean()))
            row[f"{key}_mean"] = float(hv.mean())
            row[f"{key}_highpass_rms"] = float(np.sqrt((hp ** 2).mean()))
            if key == "depth":
                row["texture_corr"] = float(np.corrcoef(np.abs(hp), grad[ground])[0, 1])
        n = (out["normal"] * 2 - 1).cpu().numpy()  # nerfstudio's frame: rotated from the scene's by the dataparser
        n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        row["normal_deg"] = float(np.degrees(np.arccos(np.clip(np.abs(n[ground] @ up_ns), -1, 1))).mean())
        rows.append(row)
    rows.sort(key=lambda r: r["elevation_deg"])
    bins = [(0, 15), (15, 30), (30, 45), (45, 90)]
    print(f"{'elevation':>10} {'views':>5} {'px':>7} {'rms med':>9} {'mean med':>9} {'hp med':>8} {'rms exp':>9} "
          f"{'hp exp':>8} {'tex corr':>8} {'n-up deg':>8}")
    summary = []
    for lo, hi in bins:
        sel = [r for r in rows if lo <= r["elevation_deg"] < hi]
        if not sel:
            continue
        wts = np.array([r["pixels"] for r in sel], dtype=float)
        avg = lambda k: float(np.sqrt((wts * np.array([r[k] for r in sel]) ** 2).sum() / wts.sum()))  # noqa: E731
        mean = lambda k: float((wts * np.array([r[k] for r in sel])).sum() / wts.sum())  # noqa: E731
        s = {"elevation": f"{lo}-{hi}", "views": len(sel), "pixels": int(wts.sum()), "rms_median": avg("depth_rms"),
             "mean_median": mean("depth_mean"), "highpass_median": avg("depth_highpass_rms"),
             "rms_expected": avg("expected_depth_rms"), "highpass_expected": avg("expected_depth_highpass_rms"),
             "texture_corr": mean("texture_corr"), "normal_deg": mean("normal_deg")}
        summary.append(s)
        print(f"{s['elevation']:>10} {s['views']:>5} {s['pixels']:>7} {s['rms_median']:>9.5f} {s['mean_median']:>9.5f} "
              f"{s['highpass_median']:>8.5f} {s['rms_expected']:>9.5f} {s['highpass_expected']:>8.5f} {s['texture_corr']:>8.3f} {s['normal_deg']:>8.2f}")
    if a.json:
        a.json.write_text(json.dumps({"summary": summary, "views": rows}, indent=1))


if __name__ == "__main__":
    main()

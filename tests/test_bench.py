"""`sugar2d-bench`: report tables, and one real end-to-end benchmark on a synthetic scene plus a
synthetic scan in 2DGS's DTU layout (COLMAP sparse/0, cameras.npz, mask/, DTU ground-truth files)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from PIL import Image
from scipy.io import savemat
from scipy.spatial.transform import Rotation

from sugar2d_method.bench.report import tables
from sugar2d_method.eval.mesh_metrics import sample_surface
from sugar2d_method.frames import FLIP_YZ
from sugar2d_method.synth.scene import SynthConfig, write_scene
from tests.helpers import run_ok

MM = 100.0  # DTU millimetres per normalised unit
OFFSET = np.array([10.0, 20.0, 30.0])


def write_dtu_scan(scene: Path, scan_dir: Path, gt_root: Path, scan: int) -> None:
    """Rewrite a sugar2d-synth scene as a 2DGS-preprocessed DTU scan (poses and points in the
    normalised frame, cameras.npz world_mat = P_norm @ inv(scale_mat)) plus DTU GT files in mm."""
    meta = json.loads((scene / "transforms.json").read_text())
    K = np.array([[meta["fl_x"], 0, meta["cx"]], [0, meta["fl_y"], meta["cy"]], [0, 0, 1.0]])
    scale_mat = np.eye(4)
    scale_mat[:3, :3] *= MM
    scale_mat[:3, 3] = OFFSET
    for sub in ("images", "mask", "sparse/0", "priors/depth", "priors/normal"):
        (scan_dir / sub).mkdir(parents=True, exist_ok=True)
    cams, image_lines = {}, []
    for i, frame in enumerate(meta["frames"]):
        name = f"{i:03d}"
        rgb = np.asarray(Image.open(scene / frame["file_path"]).convert("RGB"))
        mask = np.asarray(Image.open(scene / frame["mask_path"]).convert("L"))
        Image.fromarray(np.dstack([rgb, mask])).save(scan_dir / "images" / f"{name}.png")  # RGBA, alpha = mask
        Image.fromarray(np.dstack([mask] * 3)).save(scan_dir / "mask" / f"{name}.png")
        stem = Path(frame["file_path"]).stem
        for kind in ("depth", "normal"):
            shutil.copy(scene / "priors" / kind / f"{stem}.npy", scan_dir / "priors" / kind / f"{name}.npy")
        w2c = np.linalg.inv(np.array(frame["transform_matrix"]) @ FLIP_YZ)
        P = np.eye(4)
        P[:3, :4] = K @ w2c[:3, :4]
        cams[f"world_mat_{i}"] = P @ np.linalg.inv(scale_mat)
        cams[f"scale_mat_{i}"] = scale_mat
        x, y, z, w = Rotation.from_matrix(w2c[:3, :3]).as_quat()
        t = w2c[:3, 3]
        image_lines += [f"{i + 1} {w} {x} {y} {z} {t[0]} {t[1]} {t[2]} 1 {name}.png", ""]
    np.savez(scan_dir / "cameras.npz", **cams)
    (scan_dir / "sparse/0/cameras.txt").write_text(
        f"1 PINHOLE {meta['w']} {meta['h']} {meta['fl_x']} {meta['fl_y']} {meta['cx']} {meta['cy']}\n")
    (scan_dir / "sparse/0/images.txt").write_text("\n".join(image_lines) + "\n")
    pcd = o3d.io.read_point_cloud(str(scene / "sparse_pc.ply"))
    pts, rgb = np.asarray(pcd.points), (np.asarray(pcd.colors) * 255).round().astype(int)
    (scan_dir / "sparse/0/points3D.txt").write_text(
        "".join(f"{k + 1} {p[0]} {p[1]} {p[2]} {c[0]} {c[1]} {c[2]} 0.5\n" for k, (p, c) in enumerate(zip(pts, rgb))))
    gt = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply"))
    stl = sample_surface(np.asarray(gt.vertices), np.asarray(gt.triangles), 60000, np.random.default_rng(0))[0] * MM + OFFSET
    (gt_root / "Points" / "stl").mkdir(parents=True, exist_ok=True)
    (gt_root / "ObsMask").mkdir(parents=True, exist_ok=True)
    o3d.io.write_point_cloud(str(gt_root / "Points" / "stl" / f"stl{scan:03d}_total.ply"),
                             o3d.geometry.PointCloud(o3d.utility.Vector3dVector(stl)))
    lo, res = stl.min(0) - 20.0, 4.0
    shape = tuple(np.ceil((stl.max(0) + 20.0 - lo) / res).astype(int) + 1)
    savemat(gt_root / "ObsMask" / f"ObsMask{scan}_10.mat",
            {"ObsMask": np.ones(shape, np.uint8), "BB": np.stack([lo, lo + res * (np.array(shape) - 1)]), "Res": np.array([[res]])})
    savemat(gt_root / "ObsMask" / f"Plane{scan}.mat", {"P": np.array([[0.0], [0.0], [0.0], [1.0]])})  # no ground cut


def test_tables_paper_layout():
    results = [{"scene": s, "method": m, "chamfer": c, "train_seconds": t, "unit": "mm"}
               for s, m, c, t in [("scan24", "a", 1.0, 10), ("scan37", "a", 3.0, 30), ("scan24", "b", 0.5, 20)]]
    text = tables(results, ["a", "b"], ["scan24", "scan37"])
    assert "| method | scan24 | scan37 | mean | mean train s |" in text
    assert "| a | 1 | 3 | 2 | 20 |" in text
    assert "| b | 0.5 | - | - | - |" in text  # a missing scene leaves the mean undefined, never a partial mean
    assert "Chamfer distance (millimetres, DTU protocol" in text
    mixed = tables(results + [{"scene": "bunny", "method": "a", "chamfer": 0.01, "unit": "scene"}], ["a", "b"],
                   ["scan24", "scan37", "bunny"])
    assert "| a | 1 | 3 | 2 | 20 |" in mixed and "| method | bunny | mean | mean train s |" in mixed


@pytest.mark.slow
def test_bench_end_to_end_on_synthetic_and_dtu_layout(tmp_path):
    synth = tmp_path / "bunny"
    write_scene(synth, SynthConfig(views=10, width=64, height=48, priors="degraded", sparse_points_per_view=80))
    write_dtu_scan(synth, tmp_path / "scan7", tmp_path / "DTU", scan=7)
    exe = Path(sys.executable).parent / "sugar2d-bench"
    cmd = [exe, "--scenes", synth, tmp_path / "scan7", "--methods", "sugar2d-2dgs", "sugar2d", "--output", tmp_path / "out",
           "--max-num-iterations", "200", "--refine-iterations", "30", "--dtu-root", tmp_path / "DTU"]
    run_ok(cmd, tmp_path)
    report = (tmp_path / "out" / "report.md").read_text()
    for name in ("bunny", "scan7", "sugar2d-2dgs", "sugar2d", "mean train s", "LPIPS: not computed"):
        assert name in report
    for png in ("chamfer.png", "time_vs_quality.png", "normals.png"):
        assert Image.open(tmp_path / "out" / png).size[0] > 100
    results = {(r["scene"], r["method"]): r for r in
               (json.loads(p.read_text()) for p in (tmp_path / "out" / "runs").glob("*/*.result.json"))}
    assert len(results) == 4
    assert results[("scan7", "sugar2d")]["unit"] == "mm" and results[("bunny", "sugar2d")]["unit"] == "scene"
    for r in results.values():
        assert np.isfinite(r["chamfer"]) and r["chamfer"] > 0 and r["psnr"] > 5 and r["gaussians"] > 0
    # the bunny is radius 1 and the DTU stand-in is the same object at 100 mm per unit
    assert results[("scan7", "sugar2d-2dgs")]["chamfer"] < 100 * 0.5
    assert results[("bunny", "sugar2d")]["config"].endswith("stage2/sugar2d-refine/config.yml")
    # finished runs are skipped: a second call trains nothing
    logs = {p: p.stat().st_size for p in (tmp_path / "out" / "runs").glob("*/*.log")}
    run_ok(cmd + ["--no-normals"], tmp_path)
    assert {p: p.stat().st_size for p in (tmp_path / "out" / "runs").glob("*/*.log")} == logs

"""`sugar2d-eval mesh|oracle|dtu|views|texture`: mesh, rendered-geometry and colour quality against ground truth."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, List, Literal, Optional, Union

import numpy as np
import open3d as o3d
import tyro

from sugar2d_method.cli.common import run_cli
from sugar2d_method.eval.dtu import evaluate_dtu
from sugar2d_method.eval.mesh_metrics import MeshMetrics
from sugar2d_method.eval.object_crop import (Flatness, ObjectRegion, compare_in_region, ground_flatness, object_centre,
                                             pixel_footprint)
from sugar2d_method.eval.oracle import load_transforms, oracle
from sugar2d_method.mesh.tsdf import TSDFConfig


@dataclass
class MeshCmd:
    """Compare a predicted mesh with a ground-truth mesh (same frame)."""

    gt: Path  # ground-truth mesh (.ply/.obj)
    pred: Path  # predicted mesh
    samples: int = 200000  # area-weighted surface samples per mesh
    seed: int = 0
    json: Optional[Path] = None  # also write the figures as JSON here ("-" = stdout only JSON)
    scene: Optional[Path] = None  # the scene (transforms.json): the signed offset in training pixels; with a sugar2d-synth ground, the object crop and the ground's flatness
    res_scale: float = 1.0  # the run's camera-res-scale-factor: a training pixel is 1/this image pixels (for the offset in px)


@dataclass
class OracleCmd:
    """Fuse a synthetic scene's exact GT depth with the method's TSDF settings and evaluate it."""

    scene: tyro.conf.Positional[Path]
    tsdf: TSDFConfig = field(default_factory=TSDFConfig)
    samples: int = 200000
    json: Optional[Path] = None
    save_mesh: Optional[Path] = None  # write the oracle mesh here


@dataclass
class DTUCmd:
    """DTU Chamfer distance (mm) with 2DGS's protocol; the mesh is in the cameras' normalised frame."""

    scan: int  # DTU scan id, e.g. 24
    mesh: Path  # the reconstructed mesh (normalised IDR frame of cameras.npz)
    dtu_root: Path  # folder with ObsMask/ and Points/stl/ of the official DTU evaluation data
    masks: Path  # the scan's mask/ folder (one image per camera)
    cameras: Path  # the scan's cameras.npz (world_mat_i, scale_mat_i)
    json: Optional[Path] = None


@dataclass
class ViewsCmd:
    """Median depth and normal errors of a trained run on a synthetic scene's held-out views."""

    load_config: Path  # the run's config.yml
    scene: Path  # the sugar2d-synth scene it was trained on (GT maps)
    json: Optional[Path] = None


@dataclass
class TextureCmd:
    """PSNR/SSIM of coloured meshes (textured or vertex-coloured) rendered at a scene's views."""

    scene: Path  # the scene the meshes were made from (transforms.json, images/), meshes in its frame
    meshes: List[Path]  # textured (.obj/.glb/.ply with UVs + image) or vertex-coloured (.ply) meshes
    split: Literal["eval", "train", "all"] = "eval"  # nerfstudio's held-out views (as ns-eval), training views, or all
    json: Optional[Path] = None


def views_errors(load_config: Path, scene: Path) -> dict:
    """Load a run at full resolution and measure its eval views against the GT maps."""
    from nerfstudio.utils.eval_utils import eval_setup

    from sugar2d_method.eval.render_metrics import geometry_errors

    if not Path(load_config).is_file():
        raise ValueError(f"--load-config: no such file {load_config}")

    def full_resolution(config):
        config.pipeline.datamanager.camera_res_scale_factor = 1.0
        return config

    _, pipeline, checkpoint, step = eval_setup(Path(load_config), test_mode="test", update_config_callback=full_resolution)
    errors = geometry_errors(pipeline, scene).as_dict()
    return {"checkpoint": str(checkpoint), "step": step, "surfels": pipeline.model.num_points, **errors}


def read_mesh(path: Path, what: str) -> tuple[np.ndarray, np.ndarray]:
    if not Path(path).is_file():
        raise ValueError(f"--{what}: no such file {path}")
    mesh = o3d.io.read_triangle_mesh(str(path))
    if len(mesh.triangles) == 0:
        raise ValueError(f"--{what}: {path} has no triangles (not a readable mesh)")
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def table(m: MeshMetrics, flat: Optional[Flatness] = None, pixel: Optional[float] = None) -> str:
    rows = [("accuracy (pred->gt)", m.accuracy, m.accuracy_rel), ("completeness (gt->pred)", m.completeness, m.completeness_rel),
            ("Chamfer", m.chamfer, m.chamfer_rel)]
    lines = [f"{'metric':<26}{'absolute':>12}{'/ diagonal':>12}"]
    lines += [f"{name:<26}{a:>12.6f}{r:>12.6f}" for name, a, r in rows]
    lines += [f"{'F-score @0.5% / @1%':<26}{m.fscore_0_5:>12.4f}{m.fscore_1:>12.4f}",
              f"{'precision @0.5% / @1%':<26}{m.precision_0_5:>12.4f}{m.precision_1:>12.4f}",
              f"{'recall @0.5% / @1%':<26}{m.recall_0_5:>12.4f}{m.recall_1:>12.4f}",
              f"{'normal consistency':<26}{m.normal_consistency:>12.4f}",
              f"{'GT bbox diagonal':<26}{m.diagonal:>12.6f}",
              f"{'signed offset (median)':<26}{m.signed_offset_median:>12.6f}{m.signed_offset_median_rel:>12.6f}"
              + (f"  ({m.signed_offset_median / pixel:+.2f} px at the object)" if pixel else ""),
              f"{'samples inside the GT':<26}{m.inside_fraction:>12.4f}"]
    if flat is not None:
        lines.append(f"{'ground height rms (ring)':<26}{flat.rms:>12.6f}{flat.rms_rel:>12.6f}  ({flat.samples} samples)")
    return "\n".join(lines)


def offset_in_pixels(meta: dict, region: Optional[ObjectRegion], gt_vertices: np.ndarray, m: MeshMetrics,
                     res_scale: float, extra: dict) -> float:
    """The training pixel at the object (image pixel / `res_scale`); adds it and the signed offset in
    those pixels to `extra`."""
    pixel = pixel_footprint(meta, object_centre(region, gt_vertices)) / res_scale
    extra.update(pixel_size=pixel, signed_offset_median_px=m.signed_offset_median / pixel)
    return pixel


def report(result: dict, text: str, json_path: Optional[Path]) -> None:
    if json_path is not None and str(json_path) == "-":
        print(json.dumps(result, indent=2))
        return
    print(text)
    if json_path is not None:
        tmp = Path(str(json_path) + ".tmp")
        tmp.write_text(json.dumps(result, indent=2))
        tmp.replace(json_path)


def entrypoint() -> None:
    def main() -> None:
        cmd = tyro.cli(Union[Annotated[MeshCmd, tyro.conf.subcommand("mesh")], Annotated[OracleCmd, tyro.conf.subcommand("oracle")],
                             Annotated[DTUCmd, tyro.conf.subcommand("dtu")], Annotated[ViewsCmd, tyro.conf.subcommand("views")],
                             Annotated[TextureCmd, tyro.conf.subcommand("texture")]])
        if isinstance(cmd, MeshCmd):
            gt_v, gt_f = read_mesh(cmd.gt, "gt")
            pr_v, pr_f = read_mesh(cmd.pred, "pred")
            meta = load_transforms(cmd.scene) if cmd.scene is not None else None
            region = ObjectRegion.from_meta(meta) if meta is not None else None  # None: no ground, the whole mesh
            m, flat = compare_in_region(gt_v, gt_f, pr_v, pr_f, region, samples=cmd.samples, seed=cmd.seed)
            extra = flat.as_dict() if flat is not None else {}
            if not cmd.res_scale > 0:
                raise ValueError(f"--res-scale: expected a positive camera-res-scale-factor, got {cmd.res_scale}")
            pixel = offset_in_pixels(meta, region, gt_v, m, cmd.res_scale, extra) if meta is not None else None
            report({"gt": str(cmd.gt), "pred": str(cmd.pred), **m.as_dict(), **extra}, table(m, flat, pixel), cmd.json)
        elif isinstance(cmd, DTUCmd):
            r = evaluate_dtu(cmd.scan, cmd.mesh, cmd.dtu_root, cmd.masks, cmd.cameras)
            text = f"scan {cmd.scan}: accuracy {r.accuracy:.3f} mm, completeness {r.completeness:.3f} mm, Chamfer {r.chamfer:.3f} mm"
            report({"scan": cmd.scan, "mesh": str(cmd.mesh), **vars(r)}, text, cmd.json)
        elif isinstance(cmd, TextureCmd):
            from sugar2d_method.eval.texture_views import load_coloured_mesh, photo_errors

            rows = [{"mesh": str(m), **photo_errors(load_coloured_mesh(m), cmd.scene, cmd.split)} for m in cmd.meshes]
            text = "\n".join(f"{r['mesh']}: PSNR {r['psnr']:.2f} dB, SSIM {r['ssim']:.4f} over {r['views']} {cmd.split} views "
                             f"({r['faces']} faces, {100 * r['coverage']:.1f}% of the pixels)" for r in rows)
            report({"scene": str(cmd.scene), "split": cmd.split, "meshes": rows}, text, cmd.json)
        elif isinstance(cmd, ViewsCmd):
            r = views_errors(cmd.load_config, cmd.scene)
            text = (f"{r['views']} held-out views: median depth error {r['depth_abs']:.5f} ({100 * r['depth_rel']:.2f}%), "
                    f"normal error {r['normal_deg']:.2f} deg (median {r['normal_median_deg']:.2f}), "
                    f"coverage {100 * r['coverage']:.1f}%, {r['surfels']} surfels")
            report(r, text, cmd.json)
        else:
            m, settings, mesh = oracle(cmd.scene, cmd.tsdf, cmd.samples)
            if cmd.save_mesh is not None:
                o3d.io.write_triangle_mesh(str(cmd.save_mesh), mesh)
            meta = load_transforms(cmd.scene)
            region = ObjectRegion.from_meta(meta)
            flat = ground_flatness(np.asarray(mesh.vertices), np.asarray(mesh.triangles), region, cmd.samples) if region else None
            extra = flat.as_dict() if flat is not None else {}
            gt = o3d.io.read_triangle_mesh(str(cmd.scene / meta["sugar2d_synth"]["gt_mesh"]))
            pixel = offset_in_pixels(meta, region, np.asarray(gt.vertices), m, 1.0, extra)
            report({"scene": str(cmd.scene), "tsdf": vars(settings), **m.as_dict(), **extra}, table(m, flat, pixel), cmd.json)

    run_cli("sugar2d-eval", main)


if __name__ == "__main__":
    entrypoint()

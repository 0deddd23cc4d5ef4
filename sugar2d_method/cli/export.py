"""`sugar2d-export mesh|gaussians --load-config RUN/config.yml --output-dir DIR`.

nerfstudio's `ns-export` has no plugin hook and its mesh exporters do not work for splat models;
this exports the TSDF mesh of any nerfstudio model that renders depth (sugar2d, splatfacto) and
sugar2d's surfels as a standard 2DGS `.ply`.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal, Union

import tyro

from sugar2d_method.cli.common import run_cli
from sugar2d_method.mesh.extract import MeshExtractionConfig
from sugar2d_method.mesh.object_select import ObjectSelectConfig


@dataclass
class MeshExport:
    """TSDF mesh of a trained run rendered from its training cameras (stage 2: its refined mesh)."""

    load_config: Path  # RUN/config.yml of a trained run
    output_dir: Path  # where mesh.<format> goes
    frame: Literal["original", "normalized"] = "original"  # original = the data's world frame (undoes nerfstudio's transform)
    format: Literal["ply", "obj", "glb"] = "ply"  # glb: textured only (with --texture)
    extraction: MeshExtractionConfig = field(default_factory=lambda: MeshExtractionConfig(
        select=ObjectSelectConfig(object_only="auto")))  # object captures: the object only (--extraction.select.object-only off: the whole scene)
    texture: bool = False  # a UV atlas (xatlas) and a texture image instead of vertex colours (mesh/texture.py)
    texture_size: int = 2048  # texture width = height in pixels
    texture_source: Literal["photos", "gaussians"] = "photos"  # bake the training photos, or (stage 2) the bound Gaussians' colours


@dataclass
class GaussiansExport:
    """sugar2d Gaussians as a .ply: stage-1 surfels (2DGS layout, scale_0..1) or stage-2 (3DGS layout)."""

    load_config: Path
    output_dir: Path


def follow_run(extraction: MeshExtractionConfig, run, refined: bool) -> None:
    """The extraction options left unset (None) as the run's own mesh had them: `keep_seen` (the
    stage-1 mesh's, or the refined run's), `border` and its `border_min_views` (a stage-1 run's)."""
    if extraction.keep_seen is None:
        extraction.keep_seen = bool(run.keep_seen if refined else run.mesh.keep_seen)
    if extraction.border is None and not refined:
        extraction.border = run.mesh.border
        extraction.border_min_views = run.mesh.border_min_views


def _load(config: Path):
    from nerfstudio.utils.eval_utils import eval_setup

    if not Path(config).is_file():
        raise ValueError(f"--load-config: no such file {config}")
    _, pipeline, checkpoint, step = eval_setup(Path(config), test_mode="test")
    return pipeline, checkpoint, step


def export_mesh(cmd: MeshExport) -> Path:
    from rich.progress import track

    from sugar2d_method.mesh.extract import mesh_from_pipeline
    from sugar2d_method.mesh.io import mesh_to_original_frame, write_mesh

    from sugar2d_method.refine.model import RefineModel

    if cmd.format == "glb" and not cmd.texture:
        raise ValueError("--format glb: only for textured meshes (add --texture)")
    sel = cmd.extraction.select
    if cmd.texture_source == "gaussians" and sel.object_only == "auto":
        import dataclasses

        sel = cmd.extraction.select = dataclasses.replace(sel, object_only="off")  # its colours need every refined triangle
    if cmd.texture_source == "gaussians" and (sel.radius > 0 or sel.box is not None or sel.remove_ground or (sel.target_faces or 0) > 0
                                              or sel.object_only == "on"):
        raise ValueError("--texture-source gaussians: the Gaussians belong to the refined mesh's triangles, so it is baked "
                         "as is (no --extraction.select.*; use --texture-source photos for a cropped or decimated mesh)")
    if cmd.texture and cmd.texture_size < 16:
        raise ValueError(f"--texture-size {cmd.texture_size}: expected at least 16 pixels")
    pipeline, checkpoint, step = _load(cmd.load_config)
    path = Path(cmd.output_dir) / f"mesh.{cmd.format}"
    refined = isinstance(pipeline.model, RefineModel)
    if cmd.texture_source == "gaussians" and not refined:
        raise ValueError("--texture-source gaussians: only a stage-2 run has Gaussians bound to its triangles")
    outputs = pipeline.datamanager.train_dataparser_outputs
    transform, scale = outputs.dataparser_transform.numpy(), float(outputs.dataparser_scale)
    from sugar2d_method.mesh.extract import clean_and_select, opencv_c2ws, view_cameras
    from sugar2d_method.mesh.cleanup import SeenBy
    from sugar2d_method.mesh.object_select import CaptureGeometry, resolve

    cameras = pipeline.datamanager.train_dataset.cameras
    geometry = CaptureGeometry.from_cameras(opencv_c2ws(cameras))
    follow_run(cmd.extraction, pipeline.model.config, refined)
    note = resolve(sel, geometry)[1]
    if note:
        print(f"sugar2d-export: {note}")
    if refined:  # stage 2: its refined mesh, with only the object selection of --extraction.select
        from sugar2d_method.frames import to_original_frame

        mesh = pipeline.model.refined_mesh("normalized")
        seen_by = SeenBy(view_cameras(cameras)) if cmd.extraction.keep_seen else None
        # keep-seen cleans the refined mesh as a fused one first (the crop's pieces judged by the whole mesh)
        mesh = clean_and_select(mesh, cmd.extraction, seen_by, geometry, lambda v: to_original_frame(v, transform, scale),
                                clean=seen_by is not None)
        how = "refined stage-2 mesh"
    else:
        mesh, settings = mesh_from_pipeline(pipeline, cmd.extraction,
                                            progress=lambda it: track(it, description="rendering + TSDF fusion"))
        how = f"TSDF voxel {settings.voxel_size:.4g} and trunc {settings.sdf_trunc:.4g} nerfstudio units"
    if cmd.texture:
        return export_textured(cmd, pipeline, mesh, path, transform, scale, f"checkpoint step {step}, {how}")
    if cmd.frame == "original":
        mesh = mesh_to_original_frame(mesh, transform, scale)
    write_mesh(mesh, path)
    print(f"wrote {path}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles ({cmd.frame} frame; "
          f"checkpoint step {step}, {how})")
    return path


def training_views(pipeline):
    """(K, OpenCV w2c, RGB float) of the training views as the model saw them, at the images' size."""
    import copy

    import numpy as np

    from sugar2d_method.mesh.extract import camera_matrices

    cached = pipeline.datamanager.cached_train
    cameras = copy.deepcopy(pipeline.datamanager.train_dataset.cameras)
    for idx, data in enumerate(cached):
        image = data["image"].cpu().numpy()[..., :3]
        image = image.astype(np.float64) / 255.0 if image.dtype == np.uint8 else image.astype(np.float64)
        cam = cameras[idx : idx + 1]
        cam.rescale_output_resolution(image.shape[0] / int(cam.height[0, 0]))
        K, w2c = camera_matrices(cam, 0)
        yield K, w2c, image


def export_textured(cmd: MeshExport, pipeline, mesh, path: Path, transform, scale: float, how: str) -> Path:
    """Atlas, bake (photos or stage 2's Gaussians) in nerfstudio's frame, write in the asked frame."""
    import numpy as np
    from rich.progress import track

    from sugar2d_method.frames import to_original_frame
    from sugar2d_method.mesh.texture import bake_face_colors, bake_texture, uv_atlas, write_textured

    atlas = uv_atlas(np.asarray(mesh.vertices), np.asarray(mesh.triangles))
    if cmd.texture_source == "gaussians":
        texture = bake_face_colors(atlas, cmd.texture_size, pipeline.model.face_colors())
    else:
        texture = bake_texture(atlas, cmd.texture_size, training_views(pipeline),
                               progress=lambda views: track(views, description="baking the texture"))
    vertices = to_original_frame(atlas.vertices, transform, scale) if cmd.frame == "original" else atlas.vertices
    files = write_textured(path, vertices, atlas.faces, atlas.uvs, texture)
    print(f"wrote {', '.join(str(f) for f in files)}: {len(vertices)} vertices, {len(atlas.faces)} triangles, "
          f"{cmd.texture_size}² texture from the {cmd.texture_source} ({cmd.frame} frame; {how})")
    return path


def export_gaussians(cmd: GaussiansExport) -> Path:
    from sugar2d_method.refine.model import RefineModel
    from sugar2d_method.stage1.model import Sugar2DModel
    from sugar2d_method.stage1.ply import write_gaussians_ply

    pipeline, checkpoint, step = _load(cmd.load_config)
    out = Path(cmd.output_dir)
    if isinstance(pipeline.model, Sugar2DModel):
        params, path = pipeline.model.gauss_params, out / "surfels.ply"
    elif isinstance(pipeline.model, RefineModel):
        params, path = pipeline.model.gaussian_arrays(), out / "refined_gaussians.ply"
    else:
        raise ValueError(f"--load-config: {cmd.load_config} is not a sugar2d run (stage 1 or stage 2)")
    write_gaussians_ply(params, path)
    transforms = Path(cmd.load_config).parent / "dataparser_transforms.json"
    if transforms.is_file():
        shutil.copy(transforms, out / "dataparser_transforms.json")
    print(f"wrote {path}: {params['means'].shape[0]} Gaussians in nerfstudio's normalised frame (checkpoint step {step}; "
          f"dataparser_transforms.json beside it maps to the data's frame)")
    return path


def entrypoint() -> None:
    def main() -> None:
        cmd = tyro.cli(Union[Annotated[MeshExport, tyro.conf.subcommand("mesh")],
                             Annotated[GaussiansExport, tyro.conf.subcommand("gaussians")]])
        if isinstance(cmd, MeshExport):
            export_mesh(cmd)
        else:
            export_gaussians(cmd)

    run_cli("sugar2d-export", main)


if __name__ == "__main__":
    entrypoint()

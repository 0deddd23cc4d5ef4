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


@dataclass
class MeshExport:
    """TSDF mesh of a trained run rendered from its training cameras (stage 2: its refined mesh)."""

    load_config: Path  # RUN/config.yml of a trained run
    output_dir: Path  # where mesh.<format> goes
    frame: Literal["original", "normalized"] = "original"  # original = the data's world frame (undoes nerfstudio's transform)
    format: Literal["ply", "obj"] = "ply"
    extraction: MeshExtractionConfig = field(default_factory=MeshExtractionConfig)


@dataclass
class GaussiansExport:
    """sugar2d Gaussians as a .ply: stage-1 surfels (2DGS layout, scale_0..1) or stage-2 (3DGS layout)."""

    load_config: Path
    output_dir: Path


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

    pipeline, checkpoint, step = _load(cmd.load_config)
    path = Path(cmd.output_dir) / f"mesh.{cmd.format}"
    if isinstance(pipeline.model, RefineModel):  # stage 2: its refined mesh as is
        mesh = pipeline.model.refined_mesh(cmd.frame)
        how = "refined stage-2 mesh"
    else:
        mesh, settings = mesh_from_pipeline(pipeline, cmd.extraction,
                                            progress=lambda it: track(it, description="rendering + TSDF fusion"))
        if cmd.frame == "original":
            outputs = pipeline.datamanager.train_dataparser_outputs
            mesh = mesh_to_original_frame(mesh, outputs.dataparser_transform.numpy(), float(outputs.dataparser_scale))
        how = f"TSDF voxel {settings.voxel_size:.4g} and trunc {settings.sdf_trunc:.4g} nerfstudio units"
    write_mesh(mesh, path)
    print(f"wrote {path}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles ({cmd.frame} frame; "
          f"checkpoint step {step}, {how})")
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

"""`sugar2d-priors --data SCENE --model metric3d.onnx`: Metric3D depth/normal priors, SfM-scaled."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import tyro

from sugar2d_method.cli.common import run_cli


@dataclass
class PriorsArgs:
    """Write SCENE/priors/{depth,normal} with a Metric3D ONNX model (onnxruntime; CUDA if available)."""

    data: Path  # the scene (nerfstudio-data folder or transforms.json; or a COLMAP scene with --dataparser colmap)
    model: Path  # Metric3D ONNX file (see README: where to get it)
    dataparser: Literal["nerfstudio-data", "colmap"] = "nerfstudio-data"
    output: Optional[Path] = None  # default SCENE/priors


def entrypoint() -> None:
    def main() -> None:
        from nerfstudio.data.dataparsers.colmap_dataparser import ColmapDataParserConfig
        from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig
        from rich.progress import track

        from sugar2d_method.data.datamanager import undistorted_loader
        from sugar2d_method.priors.generate import generate_priors
        from sugar2d_method.priors.metric3d import Metric3D

        a = tyro.cli(PriorsArgs)
        if not a.data.exists():
            raise ValueError(f"--data: {a.data} not found")
        model = Metric3D(a.model)
        parser_cls = NerfstudioDataParserConfig if a.dataparser == "nerfstudio-data" else ColmapDataParserConfig
        outputs = parser_cls(data=a.data, load_3D_points=True, eval_mode="all").setup().get_dataparser_outputs("train")
        if "points3D_xyz" not in outputs.metadata:
            raise ValueError(f"--data: {a.data} has no SfM points (transforms.json ply_file_path); the scale correction needs them")
        cams = outputs.cameras
        root = a.output or (a.data if a.data.is_dir() else a.data.parent) / "priors"
        manifest = generate_priors(root, model, outputs.image_filenames, cams.get_intrinsics_matrices().numpy(),
                                   cams.camera_to_worlds.numpy(), outputs.metadata["points3D_xyz"].numpy(),
                                   float(outputs.dataparser_scale), progress=lambda it: track(it, description="Metric3D"),
                                   load=undistorted_loader(list(outputs.image_filenames),
                                                           [cams[i : i + 1] for i in range(len(cams))]))
        scales = [v["scale"] for v in manifest["images"].values()]
        fallback = [k for k, v in manifest["images"].items() if v["fallback"]]
        print(f"wrote {root}: {len(scales)} images, depth scale median {np.median(scales):.4g} "
              f"(range {min(scales):.4g}-{max(scales):.4g}), {len(fallback)} on the scene-wide scale, "
              f"normals {manifest['normals']}, {manifest['provider']}")

    run_cli("sugar2d-priors", main)


if __name__ == "__main__":
    entrypoint()

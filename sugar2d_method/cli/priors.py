"""`sugar2d-priors --data SCENE [--model NAME|FILE | --import-depth DIR]`: depth/normal priors, SfM-aligned."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional, Tuple

import numpy as np
import tyro

from sugar2d_method.cli.common import run_cli
from sugar2d_method.priors.scale_align import FAR_FACTOR


@dataclass
class PriorsArgs:
    """Write SCENE/priors/{depth,normal[,confidence]}: predicted by a Metric3D ONNX model
    (onnxruntime; CUDA if available), or imported from your own maps (--import-depth)."""

    data: Path  # the scene (nerfstudio-data folder or transforms.json; or a COLMAP scene with --dataparser colmap)
    model: Optional[str] = None  # Metric3D ONNX file, or a name (metric3d-vit-small, metric3d-vit-large) downloaded once; default $SUGAR2D_METRIC3D_ONNX, else metric3d-vit-small
    input_size: Optional[Tuple[int, int]] = None  # H W fed to a dynamic-shape model (multiples of 28; default 616 1064)
    import_depth: Optional[Path] = None  # your own depth maps, <image stem>.npy|.png|.exr, instead of a model
    import_normal: Optional[Path] = None  # your own normal maps (with --import-depth); default: derived from the depth
    depth_kind: Literal["metric", "relative", "disparity"] = "relative"  # imported depth: scale (metric/relative) or scale+shift in inverse depth (disparity) per image
    depth_unit: float = 0.001  # imported integer-PNG depth: units per count
    normal_frame: Literal["camera", "world"] = "camera"  # imported normals: camera frame or the data's world frame
    normal_axes: Literal["opencv", "opengl"] = "opencv"  # imported camera-frame normals: x right, y down, z forward (opencv) or y up, z back (opengl)
    far_factor: float = FAR_FACTOR  # no prior beyond this × the 95th-percentile SfM depth of the view (0 = no limit)
    dataparser: Literal["nerfstudio-data", "colmap"] = "nerfstudio-data"
    output: Optional[Path] = None  # default SCENE/priors


def entrypoint() -> None:
    def main() -> None:
        from nerfstudio.data.dataparsers.colmap_dataparser import ColmapDataParserConfig
        from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig
        from rich.progress import track

        from sugar2d_method.data.datamanager import undistorted_loader
        from sugar2d_method.data.priors import image_stems
        from sugar2d_method.frames import FLIP_YZ
        from sugar2d_method.priors.generate import file_loader, generate_priors
        from sugar2d_method.priors.import_priors import ImportedPriors, ImportSettings
        from sugar2d_method.priors.metric3d import Metric3D
        from sugar2d_method.priors.model_hub import resolve_model

        a = tyro.cli(PriorsArgs)
        if not a.data.exists():
            raise ValueError(f"--data: {a.data} not found")
        if a.import_normal is not None and a.import_depth is None:
            raise ValueError("--import-normal needs --import-depth (the depth of the same network or another)")
        if a.import_depth is not None and (a.model is not None or a.input_size is not None):
            raise ValueError("--import-depth replaces the model: drop --model / --input-size")
        parser_cls = NerfstudioDataParserConfig if a.dataparser == "nerfstudio-data" else ColmapDataParserConfig
        outputs = parser_cls(data=a.data, load_3D_points=True, eval_mode="all").setup().get_dataparser_outputs("train")
        if "points3D_xyz" not in outputs.metadata:
            raise ValueError(f"--data: {a.data} has no SfM points (transforms.json ply_file_path); the alignment needs them")
        cams = outputs.cameras
        paths = list(outputs.image_filenames)
        c2ws = cams.camera_to_worlds.numpy()
        Ks = cams.get_intrinsics_matrices().numpy()
        if a.import_depth is not None:
            stems = image_stems(paths)
            rot = outputs.dataparser_transform.numpy()[:3, :3]  # data frame -> nerfstudio frame
            world_to_camera = {s: (c2ws[i, :3, :3] @ FLIP_YZ[:3, :3]).T @ rot for i, s in enumerate(stems)}
            source = ImportedPriors(ImportSettings(a.import_depth, a.import_normal, a.depth_kind, a.depth_unit,
                                                   a.normal_frame, a.normal_axes), stems, world_to_camera)
            load, label = file_loader(paths, Ks), "importing priors"
        else:
            source = Metric3D(resolve_model(a.model), a.input_size)
            load = undistorted_loader(paths, [cams[i : i + 1] for i in range(len(cams))])
            label = "Metric3D"
        root = a.output or (a.data if a.data.is_dir() else a.data.parent) / "priors"
        manifest = generate_priors(root, source, paths, Ks, c2ws, outputs.metadata["points3D_xyz"].numpy(),
                                   float(outputs.dataparser_scale), progress=lambda it: track(it, description=label),
                                   load=load, far_factor=a.far_factor)
        entries = manifest["images"].values()
        scales = [v["scale"] for v in entries if v["scale"] is not None]
        fallback = [v for v in entries if v["fallback"]]
        residuals = [v["residual"] for v in entries if v["residual"] is not None]
        scale_text = f"{np.median(scales):.4g} (range {min(scales):.4g}-{max(scales):.4g})" if scales else "none"
        print(f"wrote {root}: {len(manifest['images'])} images ({manifest['depth_kind']} depth), scale median "
              f"{scale_text}, residual median "
              f"{np.median(residuals) if residuals else float('nan'):.3g}, {len(fallback)} without their own fit, "
              f"normals {manifest['normals']}, confidence {manifest['confidence']}"
              + (f", {manifest['provider']}" if "provider" in manifest else ""))

    run_cli("sugar2d-priors", main)


if __name__ == "__main__":
    entrypoint()

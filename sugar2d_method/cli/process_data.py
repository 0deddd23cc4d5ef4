"""`sugar2d-process-data --images DIR --output-dir SCENE`: photos → scene with pycolmap (offline, CPU)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import tyro

from sugar2d_method.cli.common import run_cli
from sugar2d_method.data.process_data import process_data


@dataclass
class ProcessDataArgs:
    """Structure from motion with pycolmap, undistortion, and a nerfstudio-data scene for ns-train sugar2d."""

    images: Path  # folder of photos (jpg/png/...)
    output_dir: Path  # the scene folder to write (must not exist or be empty)
    masks: Optional[Path] = None  # optional masks, one per image (same name or <stem>.png), white = keep
    matcher: Literal["exhaustive", "sequential"] = "exhaustive"  # exhaustive for object captures, sequential for videos
    downscale: int = 1  # shrink the photos by this integer factor before SfM
    single_camera: bool = True  # one shared camera for all photos; False: intrinsics per image


def entrypoint() -> None:
    def main() -> None:
        a = tyro.cli(ProcessDataArgs)
        s = process_data(a.images, a.output_dir, a.masks, a.matcher, a.downscale, a.single_camera)
        print(f"wrote {a.output_dir}: {s['registered']}/{s['images']} images registered, {s['points']} points, "
              f"mean reprojection error {s['mean_reprojection_error_px']:.3f} px")

    run_cli("sugar2d-process-data", main)


if __name__ == "__main__":
    entrypoint()

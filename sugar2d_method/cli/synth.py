"""`sugar2d-synth OUT [--mesh bunny] [--views 48] ...`: write a synthetic scene with exact GT."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from sugar2d_method.cli.common import run_cli
from sugar2d_method.synth.scene import SynthConfig, write_scene


@dataclass
class SynthArgs(SynthConfig):
    """Render a nerfstudio-data scene of a bundled mesh with exact ground truth."""

    out: tyro.conf.Positional[Path] = Path("scene")  # output folder (must not exist or be empty)


def entrypoint() -> None:
    def main() -> None:
        args = tyro.cli(SynthArgs)
        summary = write_scene(args.out, args)
        print(f"wrote {args.out}: {summary['views']} views, {summary['sparse_points']} sparse points, "
              f"object covers {100 * summary['mean_mask_coverage']:.1f}% of the pixels")

    run_cli("sugar2d-synth", main)


if __name__ == "__main__":
    entrypoint()

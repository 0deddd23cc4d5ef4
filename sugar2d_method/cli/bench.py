"""`sugar2d-bench --scenes A B --methods sugar2d sugar2d-2dgs ... --output OUT` (or `--suite
configs/bench/NAME.yaml [--root DIR]`): train, export, evaluate and report every method on every scene
(see sugar2d_method/bench/runner.py and bench/suite.py), here or on a Ray / SLURM cluster
(`--launcher`, bench/launch.py)."""

from __future__ import annotations

import platform
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import tyro

from sugar2d_method.bench.launch import LaunchSettings
from sugar2d_method.cli.common import run_cli


@dataclass
class BenchArgs:
    """Run methods on scenes (finished runs are skipped) and write OUT/report.md with plots."""

    scenes: List[Path] = field(default_factory=list)  # nerfstudio-data scenes (sugar2d-synth: with gt_mesh.ply) or DTU scans (scan<N>)
    suite: Optional[Path] = None  # a benchmark suite (configs/bench/*.yaml): scenes and settings; flags given here override it
    root: Optional[Path] = None  # the folder the suite's scenes are in (default: the suite's root)
    methods: List[str] = field(default_factory=lambda: ["sugar2d-2dgs", "sugar2d-ni", "sugar2d-np", "sugar2d-coarse",
                                                        "sugar2d"])  # paper Table 2 rows
    output: Path = Path("outputs/bench")
    max_num_iterations: Optional[int] = None  # per method (sugar2d: stage 1); default: each method's own
    refine_iterations: Optional[int] = None  # sugar2d stage 2 (default 8k)
    res_scale: float = 1.0  # camera-res-scale-factor for training
    dtu_root: Optional[Path] = None  # DTU GT folder (ObsMask/, Points/stl/) for DTU scans
    prior_model: Optional[str] = None  # Metric3D ONNX file or name for scenes without priors (default: metric3d-vit-small)
    refine_target_faces: int = 0  # sugar2d stage 2: decimate the stage-1 mesh to this many faces (0 = keep)
    extra_args: str = ""  # appended to every ns-train call (one string, split like a shell: "--a 1 --b 2")
    dataparser_args: str = ""  # after the dataparser subcommand of every ns-train call (e.g. "--eval-mode all")
    normals: bool = True  # render the normal-map comparison
    launch: tyro.conf.OmitArgPrefixes[LaunchSettings] = field(default_factory=LaunchSettings)  # where the units run: --launcher local|ray|slurm, --ray-address, --slurm-partition, ...


def parse_args(argv: Optional[List[str]] = None) -> BenchArgs:
    """The command line, on top of the `--suite` file's settings when one is given."""
    import argparse
    import dataclasses

    from sugar2d_method.bench.suite import prepare_scenes, read_suite
    from sugar2d_method.presets import apply_overrides

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--suite", type=Path)
    known, _ = pre.parse_known_args(argv)
    if known.suite is None:
        return tyro.cli(BenchArgs, args=argv)
    launch = [f.name for f in dataclasses.fields(LaunchSettings)]  # a suite sets these flat, as the flags are
    settable = [f.name for f in dataclasses.fields(BenchArgs) if f.name not in ("suite", "root", "scenes", "launch")]
    suite = read_suite(known.suite, settable + launch)
    base = BenchArgs(suite=known.suite)
    apply_overrides(base, {f"launch.{k}" if k in launch else k: v for k, v in suite.settings.items()}, str(known.suite))
    a = tyro.cli(BenchArgs, args=argv, default=base)
    if not a.scenes:
        a.scenes = prepare_scenes(suite, a.root or suite.root)
    return a


def entrypoint() -> None:
    def main() -> None:
        from sugar2d_method.bench.report import render_normals, write_report
        from sugar2d_method.bench.launch import run_sweep
        from sugar2d_method.bench.runner import BenchSettings, scene_kind

        a = parse_args()
        if not a.scenes:
            raise ValueError("--scenes: no scene given (or a --suite file that lists them)")
        for scene in a.scenes:
            if not scene.is_dir():
                raise ValueError(f"--scenes: {scene} is not a folder")
            scene_kind(scene)
        if len({s.name for s in a.scenes}) != len(a.scenes):
            raise ValueError("--scenes: scene folder names must be unique (runs are stored by name)")
        settings = BenchSettings(a.output, a.max_num_iterations, a.refine_iterations, a.res_scale, a.dtu_root,
                                 a.prior_model, shlex.split(a.extra_args), a.refine_target_faces,
                                 shlex.split(a.dataparser_args))
        units = [(scene, method) for scene in a.scenes for method in a.methods]
        results, normals = run_sweep(units, settings, a.launch), {}
        if a.normals:
            for r in results:
                if r.get("status") != "failed":
                    image = render_normals(Path(r["config"]))
                    if image is not None:
                        normals.setdefault(r["scene"], {})[r["method"]] = image
        header = (f"{time.strftime('%Y-%m-%d')}, {platform.node()} ({platform.processor() or platform.machine()}), "
                  f"iterations {a.max_num_iterations or 'method default'}, refinement {a.refine_iterations or 'default'}"
                  f"{f' on {a.refine_target_faces} faces' if a.refine_target_faces else ''}, "
                  f"resolution scale {a.res_scale}.")
        path = write_report(results, a.methods, [s.name for s in a.scenes], a.output, header, normals)
        failed = [f"{r['scene']}/{r['method']}" for r in results if r.get("status") == "failed"]
        print(f"wrote {path}" + (f"; {len(failed)} unit(s) failed: {', '.join(failed)}" if failed else ""))

    run_cli("sugar2d-bench", main)


if __name__ == "__main__":
    entrypoint()

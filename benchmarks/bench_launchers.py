"""Wall time of one tiny sweep (2 scenes x 2 methods, 60 iterations, CPU) on each `sugar2d-bench`
launcher of this machine: local, a local Ray runtime, submitit's local executor (the SLURM path).

  python benchmarks/bench_launchers.py --out outputs/bench_launchers [--cpus-per-unit 1]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sugar2d_method.synth.scene import SynthConfig, write_scene  # noqa: E402

METHODS = ["sugar2d-2dgs", "sugar2d-coarse"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_launchers"))
    ap.add_argument("--cpus-per-unit", type=int, default=1)
    a = ap.parse_args()
    scenes = []
    for name, seed in (("one", 0), ("two", 1)):
        folder = a.out / "scenes" / name
        if not (folder / "transforms.json").is_file():
            write_scene(folder, SynthConfig(views=10, width=32, height=24, priors="degraded", sparse_points_per_view=40,
                                            seed=seed))
        scenes.append(folder)
    bench = str(Path(sys.executable).parent / "sugar2d-bench")
    rows = {}
    for launcher, extra in (("local", []), ("ray", []), ("slurm", ["--slurm-executor", "local"])):
        out = a.out / launcher
        shutil.rmtree(out, ignore_errors=True)
        cmd = [bench, "--scenes", *map(str, scenes), "--methods", *METHODS, "--output", str(out),
               "--max-num-iterations", "60", "--extra-args=--machine.device-type cpu", "--no-normals",
               "--launcher", launcher, "--cpus-per-unit", str(a.cpus_per_unit), *extra]
        t0 = time.time()
        proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ})
        rows[launcher] = {"seconds": round(time.time() - t0, 1), "returncode": proc.returncode,
                          "finished": proc.stderr.count(": done in")}
        print(f"{launcher:>6}: {rows[launcher]['seconds']:.1f} s, exit {proc.returncode}, "
              f"{rows[launcher]['finished']} units finished", flush=True)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()

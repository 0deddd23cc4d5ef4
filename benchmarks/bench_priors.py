"""CPU time per image of `sugar2d-priors`: Metric3D path (a model file, or the test fixture) and import path.

The fixture (`tests/onnx_fixtures.py`: the onnx-community signature, fp16, resize + 1×1 convolutions)
costs almost nothing to run, so its figure is the pipeline's own cost per image: resize and pad to the
model input (616×1064 by default), un-pad and resize back, SfM alignment, far limit, writing. With
`--model FILE|NAME` the same is timed for a real Metric3D file (the model's inference dominates).

  python benchmarks/bench_priors.py --scene demo/bunny [--model metric3d-vit-small] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from sugar2d_method.eval.oracle import load_transforms
from sugar2d_method.priors.generate import generate_priors
from sugar2d_method.priors.import_priors import ImportedPriors, ImportSettings
from sugar2d_method.priors.metric3d import Metric3D
from sugar2d_method.priors.model_hub import resolve_model


def scene_inputs(scene: Path):
    meta = json.loads((scene / "transforms.json").read_text())
    frames = meta["frames"]
    paths = [scene / f["file_path"] for f in frames]
    K = np.array([[meta["fl_x"], 0, meta["cx"]], [0, meta["fl_y"], meta["cy"]], [0, 0, 1]])
    c2ws = np.array([f["transform_matrix"] for f in frames])
    points = np.asarray(o3d.io.read_point_cloud(str(scene / meta["ply_file_path"])).points)
    return paths, np.repeat(K[None], len(paths), 0), c2ws, points


def timed(source, scene: Path, out: Path) -> float:
    paths, Ks, c2ws, points = scene_inputs(scene)
    t0 = time.perf_counter()
    generate_priors(out, source, paths, Ks, c2ws, points, 1.0)
    return (time.perf_counter() - t0) / len(paths)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--model", default=None, help="a Metric3D file or name (default: the test fixture only)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    load_transforms(a.scene)  # checks the scene
    results = {"scene": str(a.scene), "images": len(scene_inputs(a.scene)[0])}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's tests/, not an installed one
        from tests import onnx_fixtures

        fixture = Metric3D(onnx_fixtures.build(tmp / "fixture_fp16.onnx", fp16=True))
        results["fixture_s_per_image"] = timed(fixture, a.scene, tmp / "fixture")
        results["fixture_input_size"] = list(fixture.input_size)
        gt_dir = a.scene / "gt" / "depth"
        if gt_dir.is_dir():
            stems = [p.stem for p in scene_inputs(a.scene)[0]]
            source = ImportedPriors(ImportSettings(gt_dir, depth_kind="relative"), stems)
            results["import_s_per_image"] = timed(source, a.scene, tmp / "import")
        if a.model:
            model = Metric3D(resolve_model(a.model))
            results["model"] = str(model.path)
            results["model_provider"] = model.provider
            results["model_s_per_image"] = timed(model, a.scene, tmp / "model")
    print(json.dumps(results, indent=2))
    if a.json:
        a.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()

"""End to end on a CPU: `ns-train sugar2d` on a tiny generated scene, `ns-eval`, and a resume."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sugar2d_method.checkpoints import allow_numpy_scalars

BIN = Path(sys.executable).parent


def run(cmd: list, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=900, env=env, cwd=cwd)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out


def _means(ckpt: Path) -> torch.Tensor:
    allow_numpy_scalars()
    return torch.load(ckpt, map_location="cpu")["pipeline"]["_model.gauss_params.means"]


@pytest.mark.slow
def test_train_eval_and_resume(tmp_path):
    scene = tmp_path / "scene"
    run([BIN / "sugar2d-synth", scene, "--views", "12", "--width", "48", "--height", "36", "--priors", "degraded"], tmp_path)
    common = [BIN / "ns-train", "sugar2d", "--data", scene, "--output-dir", tmp_path / "out", "--vis", "tensorboard",
              "--timestamp", "run", "--steps-per-eval-image", "20"]
    out = run([*common, "--max-num-iterations", "40"], tmp_path)
    log = out.stdout + out.stderr
    run_dir = tmp_path / "out" / "scene" / "sugar2d" / "run"
    assert "DBSCAN pruning" in log and "densify cloned" in log
    first = run_dir / "nerfstudio_models" / "step-000000039.ckpt"
    assert first.is_file() and (run_dir / "config.yml").is_file()

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir))
    events.Reload()
    scalars = set(events.Tags()["scalars"])
    for key in ("photometric", "normal_prior", "depth_normal", "distortion"):
        assert f"Train Loss Dict/{key}" in scalars
    assert {"Eval Images/normal", "Eval Images/prior_normal", "Eval Images/depth"} <= set(events.Tags()["images"])

    run([BIN / "ns-eval", "--load-config", run_dir / "config.yml", "--output-path", tmp_path / "eval.json"], tmp_path)
    results = json.loads((tmp_path / "eval.json").read_text())["results"]
    assert results["psnr"] > 5 and "ssim" in results

    # resume from the checkpoint: the parameters must keep training (nerfstudio 1.1.5's stale-optimizer bug)
    a = _means(first)
    run([*common, "--max-num-iterations", "10", "--load-dir", run_dir / "nerfstudio_models"], tmp_path)
    second = run_dir / "nerfstudio_models" / "step-000000049.ckpt"
    assert second.is_file()
    b = _means(second)
    assert a.shape == b.shape  # past the densification window of the 40-step schedule
    assert (a - b).abs().max() > 1e-6

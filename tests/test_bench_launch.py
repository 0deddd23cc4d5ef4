"""`sugar2d-bench --launcher local|ray|slurm`: the same tiny sweep on each launcher gives the same report
rows; a failing unit is reported and the others finish; a re-run skips finished units and retries a
failed one only with --retry-failed. Ray runs as a real local runtime, SLURM through submitit's local
executor (the same submission code path)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sugar2d_method.bench.launch import LaunchSettings, plan, run_sweep, trains_on_cuda
from sugar2d_method.bench.report import tables
from sugar2d_method.bench.runner import BenchSettings
from sugar2d_method.synth.scene import SynthConfig, write_scene

METHODS = ["sugar2d-coarse"]  # one trained method (CI time); the failing one makes the second column
FIGURES = ("chamfer", "fscore_1", "fscore_0_5", "psnr", "gaussians")


def test_cuda_detection_follows_the_device_flag():
    assert trains_on_cuda(BenchSettings(Path("o")))
    assert not trains_on_cuda(BenchSettings(Path("o"), extra_args=["--machine.device-type", "cpu"]))
    assert not trains_on_cuda(BenchSettings(Path("o"), extra_args=["--machine.device-type=cpu"]))


def test_missing_extra_is_one_line(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_submitit(name, *args, **kwargs):
        if name == "submitit":
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_submitit)
    with pytest.raises(ValueError, match=r"submitit is not installed; install the cluster extra"):
        run_sweep([(tmp_path / "scene", "m")], BenchSettings(tmp_path / "out"), LaunchSettings(launcher="slurm"))


def test_report_shows_a_failed_unit():
    results = [{"scene": "a", "method": "m", "chamfer": 0.1, "unit": "scene", "status": "ok"},
               {"scene": "a", "method": "bad", "status": "failed", "error": "RuntimeError: ns-train failed (exit 2)"}]
    text = tables(results, ["m", "bad"], ["a"])
    assert "| bad | failed | - |" in text and "| a | bad | failed: RuntimeError: ns-train failed (exit 2) |" in text


def _sweep(out: Path, scenes, launcher: str, extra=(), env_threads: bool = True) -> subprocess.CompletedProcess:
    cmd = [str(Path(sys.executable).parent / "sugar2d-bench"), "--scenes", *map(str, scenes),
           "--methods", *METHODS, "no-such-method", "--output", str(out), "--max-num-iterations", "60",
           "--extra-args=--machine.device-type cpu", "--no-normals", "--launcher", launcher,
           "--cpus-per-unit", "1", *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # same arithmetic on every launcher
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


def _rows(out: Path) -> dict:
    rows = {}
    for p in (out / "runs").glob("*/*.result.json"):
        r = json.loads(p.read_text())
        rows[(r["scene"], r["method"])] = {k: r.get(k) for k in FIGURES}
    return rows


@pytest.mark.slow
def test_tiny_sweep_on_every_launcher(tmp_path):
    pytest.importorskip("ray")
    pytest.importorskip("submitit")
    scenes = [tmp_path / "one"]  # one scene (CI time): a trained unit and a failing one per launcher
    write_scene(scenes[0], SynthConfig(views=10, width=32, height=24, priors="degraded", sparse_points_per_view=40, seed=0))
    local = _sweep(tmp_path / "local", scenes, "local")
    ray = _sweep(tmp_path / "ray", scenes, "ray")
    slurm = _sweep(tmp_path / "slurm", scenes, "slurm", ["--slurm-executor", "local"])

    reference = _rows(tmp_path / "local")
    assert len(reference) == 1
    for out, proc in ((tmp_path / "ray", ray), (tmp_path / "slurm", slurm)):
        rows = _rows(out)
        assert rows.keys() == reference.keys()
        for unit, figures in reference.items():
            # training is the same to the bit (PSNR, Gaussian count); the mesh figures move by ~1e-4
            # between any two runs (Open3D's TSDF integration order), so they get a tolerance
            assert rows[unit]["psnr"] == figures["psnr"] and rows[unit]["gaussians"] == figures["gaussians"], (out.name, unit)
            for key in ("chamfer", "fscore_1", "fscore_0_5"):
                assert rows[unit][key] == pytest.approx(figures[key], rel=5e-3), (out.name, unit, key)
        # the failing method is reported per scene, with its error, and did not stop the others
        report = (out / "report.md").read_text()
        assert report.count("| no-such-method | failed:") == 1
        assert "1 unit(s) failed" in proc.stdout
        assert "running 0, queued 0, finished 1, failed 1" in proc.stderr
        assert not list(out.glob("runs/*/*.running"))
    assert "[bench] one / sugar2d-coarse: done in" in local.stderr

    # a re-run on another launcher trains nothing and reports the failure again; --retry-failed retries it
    logs = {p: p.stat().st_size for p in (tmp_path / "ray" / "runs").glob("*/*.log")}
    again = _sweep(tmp_path / "ray", scenes, "local")
    assert "one / sugar2d-coarse: finished, skipped" in again.stderr
    assert "one / no-such-method: failed (--retry-failed runs it again), skipped" in again.stderr
    grown = {p for p in (tmp_path / "ray" / "runs").glob("*/*.log") if p.stat().st_size != logs.get(p)}
    assert not grown
    retry = _sweep(tmp_path / "ray", scenes, "ray", ["--retry-failed"])
    assert "1 unit(s) to run" in retry.stderr
    grown = {p.name for p in (tmp_path / "ray" / "runs").glob("*/*.log") if p.stat().st_size != logs.get(p)}
    assert grown == {"no-such-method.log"}


def test_plan_skips_finished_and_failed(tmp_path):
    settings = BenchSettings(tmp_path)
    runs = tmp_path / "runs" / "s"
    runs.mkdir(parents=True)
    (runs / "a.result.json").write_text(json.dumps({"scene": "s", "method": "a", "chamfer": 1.0}))
    (runs / "b.failed.json").write_text(json.dumps({"scene": "s", "method": "b", "status": "failed", "error": "x"}))
    (runs / "c.running").write_text("stale")
    units = [(tmp_path / "s", m) for m in "abc"]
    known, todo = plan(units, settings, retry_failed=False)
    assert known[units[0]]["status"] == "ok" and known[units[1]]["error"] == "x" and todo == [units[2]]
    assert not (runs / "c.running").exists()  # a marker left by an interrupted sweep is cleared
    assert plan(units, settings, retry_failed=True)[1] == units[1:]

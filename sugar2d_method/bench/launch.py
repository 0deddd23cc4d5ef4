"""Where the units of a benchmark run: here one after another (`local`), as Ray tasks (`ray`), or as a
SLURM job array through submitit (`slurm`).

A unit is one (scene, method): `run_unit` trains, exports and evaluates it (bench/runner.py) and
never raises. Everything a unit leaves is in the benchmark's output folder, which every worker must
see at the same path (a shared filesystem on a cluster):
- `runs/<scene>/<method>.result.json`: finished; a later sweep skips it;
- `runs/<scene>/<method>.failed.json`: the error of a failed unit; a later sweep reports it again
  without re-running it, unless `retry_failed`;
- `runs/<scene>/<method>.running`: present while the unit runs (how the progress line tells running
  from queued on any launcher).
The report is built from those files, so a sweep interrupted on any launcher resumes by re-running
the same command.

Ray and submitit are the `cluster` extra, imported only when chosen.
"""

from __future__ import annotations

import json
import os
import sys
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Dict, List, Literal, Optional, Sequence, Tuple

from .runner import BenchSettings, run_one

Unit = Tuple[Path, str]  # (scene folder, method)
POLL_SECONDS = 2.0


@dataclass
class LaunchSettings:
    """How the units of a sweep are run (see sugar2d_method/bench/launch.py)."""

    launcher: Literal["local", "ray", "slurm"] = "local"  # local: one after another on this machine
    retry_failed: bool = False  # run the units whose last attempt failed again (default: report them as failed)
    gpus_per_unit: Optional[float] = None  # GPUs each unit asks for; None: 1 when training on CUDA, else 0
    cpus_per_unit: int = 1  # CPU cores each unit asks for (Ray num_cpus, SLURM cpus-per-task)
    ray_address: Optional[str] = None  # "auto", HOST:PORT or ray://HOST:PORT; None: start a local Ray for the run
    slurm_partition: Optional[str] = None  # SLURM partition (None: the cluster's default)
    slurm_time_min: int = 120  # SLURM time limit per unit, minutes
    slurm_array_parallelism: int = 64  # at most this many units of the job array run at once
    slurm_executor: Literal["slurm", "local"] = "slurm"  # "local": submitit's local executor (same code path, this machine)


def _paths(settings: BenchSettings, scene: Path, method: str) -> Dict[str, Path]:
    root = settings.output / "runs" / scene.name
    return {"result": root / f"{method}.result.json", "failed": root / f"{method}.failed.json",
            "running": root / f"{method}.running"}


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def run_unit(scene: Path, method: str, settings: BenchSettings) -> dict:
    """Run one unit where this process is (any launcher's worker); a failure becomes a result with
    `status: failed` and the error, stored in `<method>.failed.json`, instead of an exception."""
    paths = _paths(settings, scene, method)
    paths["running"].parent.mkdir(parents=True, exist_ok=True)
    paths["running"].write_text(f"{os.uname().nodename} {os.getpid()} {time.time():.0f}\n")
    t0 = time.time()
    try:
        result = {**run_one(scene, method, settings), "status": "ok"}
        paths["failed"].unlink(missing_ok=True)
    except Exception as exc:  # noqa: BLE001 - any failure of a unit is reported, never aborts the sweep
        message = str(exc).strip().splitlines()
        result = {"scene": scene.name, "method": method, "status": "failed",
                  "error": f"{type(exc).__name__}: {message[0] if message else ''}", "seconds": round(time.time() - t0, 1),
                  "traceback": traceback.format_exc()[-4000:]}
        _write_json(paths["failed"], result)
    finally:
        paths["running"].unlink(missing_ok=True)
    return result


def _launcher_failure(settings: BenchSettings, unit: Unit, error: str) -> dict:
    """The failed result of a unit whose worker or job died before `run_unit` could report, stored
    like `run_unit`'s own failures."""
    result = {"scene": unit[0].name, "method": unit[1], "status": "failed", "error": error}
    _write_json(_paths(settings, *unit)["failed"], result)
    return result


def trains_on_cuda(settings: BenchSettings) -> bool:
    """Whether the units train on CUDA: nerfstudio's default unless `--machine.device-type` says otherwise."""
    args = settings.extra_args
    for i, arg in enumerate(args):
        if arg.startswith("--machine.device-type"):
            value = arg.split("=", 1)[1] if "=" in arg else (args[i + 1] if i + 1 < len(args) else "")
            return value == "cuda"
    return True


class Progress:
    """One line per finished unit, with the live count of running / queued / finished / failed."""

    def __init__(self, settings: BenchSettings, units: Sequence[Unit], stream=sys.stderr) -> None:
        self.settings, self.pending, self.stream = settings, list(units), stream
        self.finished = self.failed = 0

    def counts(self) -> str:
        running = sum(_paths(self.settings, s, m)["running"].is_file() for s, m in self.pending)
        return (f"running {running}, queued {len(self.pending) - running}, finished {self.finished}, "
                f"failed {self.failed}")

    def done(self, unit: Unit, result: dict) -> None:
        self.pending.remove(unit)
        scene, method = unit
        if result.get("status") == "failed":
            self.failed += 1
            what = f"FAILED after {result.get('seconds', 0):.0f} s: {result.get('error')}"
        else:
            self.finished += 1
            chamfer = result.get("chamfer")
            what = f"done in {result.get('train_seconds', 0) + result.get('export_seconds', 0):.0f} s"
            if chamfer is not None:
                what += f", Chamfer {chamfer:.4g}"
        print(f"[bench] {scene.name} / {method}: {what} ({self.counts()})", file=self.stream, flush=True)


def plan(units: Sequence[Unit], settings: BenchSettings, retry_failed: bool) -> Tuple[Dict[Unit, dict], List[Unit]]:
    """Results already on disk (finished, and failed unless `retry_failed`) and the units left to run."""
    known, todo = {}, []
    for scene, method in units:
        paths = _paths(settings, scene, method)
        if paths["result"].is_file():
            known[(scene, method)] = {**json.loads(paths["result"].read_text()), "status": "ok"}
        elif paths["failed"].is_file() and not retry_failed:
            known[(scene, method)] = json.loads(paths["failed"].read_text())
        else:
            paths["running"].unlink(missing_ok=True)  # left by an interrupted sweep
            todo.append((scene, method))
    return known, todo


def _import(name: str):
    try:
        return __import__(name)
    except ImportError:
        raise ValueError(f"--launcher: {name} is not installed; install the cluster extra: "
                         "pip install -e '.[cluster]'") from None


def _launch_local(todo: Sequence[Unit], settings: BenchSettings, launch: LaunchSettings,
                  progress: Progress) -> Dict[Unit, dict]:
    out = {}
    for unit in todo:
        out[unit] = run_unit(*unit, settings)
        progress.done(unit, out[unit])
    return out


def _launch_ray(todo: Sequence[Unit], settings: BenchSettings, launch: LaunchSettings,
                progress: Progress) -> Dict[Unit, dict]:
    ray = _import("ray")
    started_here = not ray.is_initialized()
    if started_here:
        if launch.ray_address:
            ray.init(address=launch.ray_address, log_to_driver=False)
        else:
            ray.init(include_dashboard=False, log_to_driver=False)
    try:
        gpus = launch.gpus_per_unit if launch.gpus_per_unit is not None else (1.0 if trains_on_cuda(settings) else 0.0)
        task = ray.remote(run_unit).options(num_cpus=launch.cpus_per_unit, num_gpus=gpus, max_retries=0)
        refs = {task.remote(scene, method, settings): (scene, method) for scene, method in todo}
        out, pending = {}, list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=POLL_SECONDS)
            for ref in ready:
                unit = refs[ref]
                try:
                    out[unit] = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a worker that died (killed, out of memory)
                    out[unit] = _launcher_failure(settings, unit, f"Ray task failed: {str(exc).strip().splitlines()[0]}")
                progress.done(unit, out[unit])
        return out
    finally:
        if started_here:
            ray.shutdown()


def _launch_slurm(todo: Sequence[Unit], settings: BenchSettings, launch: LaunchSettings,
                  progress: Progress) -> Dict[Unit, dict]:
    submitit = _import("submitit")
    folder = settings.output / "slurm" / "%j"
    executor = submitit.AutoExecutor(folder=folder, cluster="local" if launch.slurm_executor == "local" else "slurm")
    gpus = launch.gpus_per_unit if launch.gpus_per_unit is not None else (1 if trains_on_cuda(settings) else 0)
    params = {"name": "sugar2d-bench", "timeout_min": launch.slurm_time_min, "cpus_per_task": launch.cpus_per_unit,
              "gpus_per_node": int(gpus), "nodes": 1, "tasks_per_node": 1,
              "slurm_array_parallelism": launch.slurm_array_parallelism}
    if launch.slurm_partition:
        params["slurm_partition"] = launch.slurm_partition
    executor.update_parameters(**params)
    with executor.batch():  # one job array
        jobs = [(executor.submit(run_unit, scene, method, settings), (scene, method)) for scene, method in todo]
    out, pending = {}, list(jobs)
    while pending:
        still = []
        for job, unit in pending:
            if not job.done():
                still.append((job, unit))
                continue
            try:
                out[unit] = job.result()
            except Exception as exc:  # noqa: BLE001 - the job itself failed (time limit, node failure)
                out[unit] = _launcher_failure(settings, unit,
                                              f"SLURM job {job.job_id} failed: {str(exc).strip().splitlines()[-1]}")
            progress.done(unit, out[unit])
        pending = still
        if pending:
            time.sleep(POLL_SECONDS)
    return out


LAUNCHERS: Dict[str, Callable[..., Dict[Unit, dict]]] = {"local": _launch_local, "ray": _launch_ray,
                                                          "slurm": _launch_slurm}


def run_sweep(units: Sequence[Unit], settings: BenchSettings, launch: LaunchSettings) -> List[dict]:
    """Every unit's result in `units` order: from disk when already run, else from the chosen launcher."""
    if launch.launcher not in LAUNCHERS:
        raise ValueError(f"--launcher: expected one of {', '.join(LAUNCHERS)}, got {launch.launcher!r}")
    settings = replace(settings, output=settings.output.resolve(),
                       dtu_root=settings.dtu_root.resolve() if settings.dtu_root else None)
    units = [(scene.resolve(), method) for scene, method in units]
    known, todo = plan(units, settings, launch.retry_failed)
    for (scene, method), r in known.items():
        state = "failed (--retry-failed runs it again)" if r.get("status") == "failed" else "finished"
        print(f"[bench] {scene.name} / {method}: {state}, skipped", file=sys.stderr, flush=True)
    if todo:
        progress = Progress(settings, todo)
        print(f"[bench] {len(todo)} unit(s) to run on launcher {launch.launcher} ({progress.counts()})",
              file=sys.stderr, flush=True)
        known.update(LAUNCHERS[launch.launcher](todo, settings, launch, progress))
    return [known[u] for u in units]

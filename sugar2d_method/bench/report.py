"""`report.md` and PNG plots of a benchmark's results (paper layout: methods × scenes).

Tables: per-scene Chamfer with the mean over scenes and the mean training time (paper Tables 1-3),
one table per unit (DTU millimetres, synthetic scene units), then every figure per (scene,
method). Plots: Chamfer per method relative to the scene's best method (bars, one colour per
scene), time vs quality (that relative Chamfer against mean training time), and a normal-map comparison (the first
held-out view of each scene rendered by each method that renders normals).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np


def _fmt(v: Optional[float], digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"


def _mean(values: Sequence[Optional[float]]) -> Optional[float]:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals and len(vals) == len(values) else None


def tables(results: List[dict], methods: Sequence[str], scenes: Sequence[str]) -> str:
    by = {(r["scene"], r["method"]): r for r in results}
    unit_of = {r["scene"]: r.get("unit") for r in results if r.get("unit")}
    lines: List[str] = []
    for unit in dict.fromkeys(unit_of[s] for s in scenes if s in unit_of):  # one table per unit, never mixed
        group = [s for s in scenes if unit_of.get(s) == unit]
        label = "millimetres, DTU protocol" if unit == "mm" else "scene units, sugar2d-eval mesh"
        lines += [f"### Chamfer distance ({label}; lower is better)", "",
                  "| method | " + " | ".join(group) + " | mean | mean train s |", "|---|" + "---|" * (len(group) + 2)]
        for m in methods:
            ch = [by.get((s, m), {}).get("chamfer") for s in group]
            cells = ["failed" if by.get((s, m), {}).get("status") == "failed" else _fmt(c) for s, c in zip(group, ch)]
            ts = [by.get((s, m), {}).get("train_seconds") for s in group]
            lines.append(f"| {m} | " + " | ".join(cells) + f" | {_fmt(_mean(ch))} | {_fmt(_mean(ts), 4)} |")
        lines.append("")
    lines += ["### Every figure", "",
              "| scene | method | Chamfer | F@1% | F@0.5% | NC | PSNR | SSIM | LPIPS | Gaussians | train s | export s |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in scenes:
        for m in methods:
            r = by.get((s, m))
            if r is None:
                continue
            if r.get("status") == "failed":
                error = str(r.get("error", "")).replace("|", "/")
                lines.append(f"| {s} | {m} | failed: {error} |" + " |" * 10)
                continue
            lines.append(
                f"| {s} | {m} | {_fmt(r.get('chamfer'))} | {_fmt(r.get('fscore_1'), 3)} | {_fmt(r.get('fscore_0_5'), 3)} | "
                f"{_fmt(r.get('normal_consistency'), 3)} | {_fmt(r.get('psnr'), 4)} | {_fmt(r.get('ssim'), 3)} | "
                f"{_fmt(r.get('lpips'), 3)} | {r.get('gaussians') or '-'} | {_fmt(r.get('train_seconds'), 4)} | "
                f"{_fmt(r.get('export_seconds'), 3)} |")
    return "\n".join(lines)


def _pyplot():
    """matplotlib's pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_chamfer(results: List[dict], methods: Sequence[str], scenes: Sequence[str], path: Path) -> None:
    plt = _pyplot()
    by = {(r["scene"], r["method"]): r for r in results}
    fig, ax = plt.subplots(figsize=(1.2 + 1.1 * len(methods) * max(1, len(scenes)) / 2, 3.6))
    width = 0.8 / max(1, len(scenes))
    x = np.arange(len(methods))
    for k, s in enumerate(scenes):
        vals = np.array([by.get((s, m), {}).get("chamfer") or np.nan for m in methods], dtype=float)
        best = np.nanmin(vals) if np.isfinite(vals).any() else 1.0
        ax.bar(x + (k - (len(scenes) - 1) / 2) * width, vals / best, width, label=s)
    ax.set_xticks(x, methods, rotation=20, ha="right")
    ax.set_ylabel("Chamfer / best method of the scene")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_time_quality(results: List[dict], methods: Sequence[str], scenes: Sequence[str], path: Path) -> None:
    plt = _pyplot()
    by = {(r["scene"], r["method"]): r for r in results}
    fig, ax = plt.subplots(figsize=(5, 3.6))
    best = {s: min((by[(s, m)]["chamfer"] for m in methods if by.get((s, m), {}).get("chamfer") is not None),
                   default=None) for s in scenes}
    for m in methods:
        ch = _mean([by.get((s, m), {}).get("chamfer") / best[s] if by.get((s, m), {}).get("chamfer") is not None
                    else None for s in scenes])
        ts = _mean([by.get((s, m), {}).get("train_seconds") for s in scenes])
        if ch is not None and ts is not None:
            ax.scatter([ts], [ch])
            ax.annotate(m, (ts, ch), fontsize=8, xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("mean training time (s)")
    ax.set_ylabel("mean Chamfer / best of the scene")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def render_normals(config: Path) -> Optional[np.ndarray]:
    """Normal map [H,W,3] in [0,1] of the first held-out view of a run, or None if the model renders none."""
    import torch
    from nerfstudio.utils.eval_utils import eval_setup

    _, pipeline, _, _ = eval_setup(config, test_mode="test")
    cameras = pipeline.datamanager.eval_dataset.cameras
    with torch.no_grad():
        outputs = pipeline.model.get_outputs_for_camera(cameras[0:1].to(pipeline.device))
    if "normal" not in outputs:
        return None
    return outputs["normal"].detach().cpu().numpy().clip(0, 1)


def plot_normals(normals: Dict[str, Dict[str, np.ndarray]], methods: Sequence[str], scenes: Sequence[str],
                 path: Path) -> None:
    plt = _pyplot()
    cols = [m for m in methods if any(m in normals.get(s, {}) for s in scenes)]
    if not cols:
        return
    fig, axes = plt.subplots(len(scenes), len(cols), figsize=(2.4 * len(cols), 2.0 * len(scenes)), squeeze=False)
    for i, s in enumerate(scenes):
        for j, m in enumerate(cols):
            ax = axes[i][j]
            ax.axis("off")
            if m in normals.get(s, {}):
                ax.imshow(normals[s][m])
            if i == 0:
                ax.set_title(m, fontsize=8)
        axes[i][0].text(-0.05, 0.5, s, transform=axes[i][0].transAxes, rotation=90, va="center", ha="right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(results: List[dict], methods: Sequence[str], scenes: Sequence[str], out: Path,
                 header: str, normals: Dict[str, Dict[str, np.ndarray]]) -> Path:
    """Write out/report.md, out/chamfer.png, out/time_vs_quality.png, out/normals.png."""
    out.mkdir(parents=True, exist_ok=True)
    plot_chamfer(results, methods, scenes, out / "chamfer.png")
    plot_time_quality(results, methods, scenes, out / "time_vs_quality.png")
    plot_normals(normals, methods, scenes, out / "normals.png")
    has_lpips = any(r.get("lpips") is not None for r in results)
    text = "\n".join([
        "# sugar2d benchmark", "", header, "",
        tables(results, methods, scenes), "",
        "LPIPS: " + ("from ns-eval." if has_lpips else "not computed (its weights are not available offline; "
                     "nothing is downloaded)."), "",
        "![Chamfer per method](chamfer.png)", "", "![time vs quality](time_vs_quality.png)", "",
        "![normal maps, first held-out view](normals.png)" if (out / "normals.png").is_file() else "", "",
    ])
    tmp = out / ".report.md.tmp"
    tmp.write_text(text)
    tmp.replace(out / "report.md")
    return out / "report.md"

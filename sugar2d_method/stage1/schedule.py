"""Iteration schedule of stage 1, defined on the paper's 30k iterations and scaled to the run.

Every step number below is the paper's (2DGS `train.py` / 2D-SuGaR §2.1) for a 30 000-iteration run.
A run of T iterations uses round(step · T / 30000) for each, so `--max-num-iterations 3000` keeps the
paper's proportions (densify 50–1500 every 10, opacity reset every 300, SH +1 every 100, Ld from
300, Lc from 700, DBSCAN at 700, position LR decayed over 3000). Intervals never drop below 1.

The densification interval is also the window over which 2DGS averages each surfel's view-space
gradient before it clones or splits: at 30k iterations, 100 steps, one to two passes over a DTU
scan's 49–64 views. Scaled to a short run that window shrinks to a few views (3 at 1000
iterations), the average is a handful of noisy samples from surfels that had no time to settle,
and the ~150 densifications multiply the count on every textured or unconstrained region.
`scaled_schedule(..., views=N)` therefore keeps the window at least one pass over the N training
views, never longer than the paper's interval, so a 30k run is unchanged. `densify_window` picks it:
on an unmasked capture every pixel is scene, the sky and a textured ground included, and the
scaled interval grew the bundled path-traced bunny to 407k surfels by step 498 of 1000 (5–10 s per
step); with masks compositing a random background the surfels live on the object, and there the
scaled interval measured better (bundled bunny, 1000 iterations: Chamfer 0.00522 with 77k surfels
against 0.00715 with 37k; benchmarks/RESULTS.md). So "auto" is "views" without masks, "scaled"
with them. The model's `densify_window_passes` sets the `views` window to a fraction of a pass (the
`views` argument here is then that many views). `entropy_until` ends the optional opacity entropy
of SuGaR's coarse stage (the model's `lambda_opacity_entropy`), which runs from the end of
densification for SuGaR's 2000 steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

PAPER_ITERATIONS = 30000  # paper: 30k iterations of stage 1


@dataclass(frozen=True)
class PaperSchedule:
    """Stage-1 step numbers for a 30k run (2DGS defaults, 2D-SuGaR's DBSCAN step)."""

    densify_from: int = 500  # 2DGS densify_from_iter
    densify_until: int = 15000  # 2DGS densify_until_iter
    densify_interval: int = 100  # 2DGS densification_interval
    opacity_reset_interval: int = 3000  # 2DGS opacity_reset_interval
    size_prune_from: int = 3000  # 2DGS: screen/world size pruning once iteration > 3000
    sh_interval: int = 1000  # 2DGS: SH degree +1 every 1000 iterations
    distortion_from: int = 3000  # 2DGS: λd active after 3000
    depth_normal_from: int = 7000  # 2DGS: λc active after 7000
    dbscan_at: int = 7000  # 2D-SuGaR supplementary §2: DBSCAN pruning at 7k
    entropy_until: int = 17000  # SuGaR's opacity entropy for 2000 steps after densification (its 7k-9k), then opacities < 0.5 pruned (the model's lambda_opacity_entropy)


@dataclass(frozen=True)
class RunSchedule:
    """The paper schedule scaled to a run of `total` iterations."""

    total: int
    densify_from: int
    densify_until: int
    densify_interval: int
    opacity_reset_interval: int
    size_prune_from: int
    sh_interval: int
    distortion_from: int
    depth_normal_from: int
    dbscan_at: int
    entropy_until: int


def densify_window(mode: str, metadata: Mapping) -> str:
    """"views" or "scaled" for `mode` ("auto", "views", "scaled"; see the module docstring), "auto"
    deciding by `metadata["has_masks"]` (set by the sugar2d datamanager)."""
    if mode not in ("auto", "views", "scaled"):
        raise ValueError(f"densify_window: expected 'auto', 'views' or 'scaled', got {mode!r}")
    if mode != "auto":
        return mode
    return "scaled" if metadata.get("has_masks", False) else "views"


def scaled_schedule(total: int, paper: PaperSchedule = PaperSchedule(), views: int = 0) -> RunSchedule:
    """Scale every step of `paper` by total / 30000 (intervals at least 1); with `views` > 0 the
    densification interval is at least min(views, the paper's interval) (see the module docstring)."""
    if total <= 0:
        raise ValueError(f"max_num_iterations: expected a positive iteration count, got {total}")
    f = total / PAPER_ITERATIONS
    at = lambda step: int(round(step * f))  # noqa: E731
    every = lambda step: max(1, at(step))  # noqa: E731
    return RunSchedule(
        total=total, densify_from=at(paper.densify_from), densify_until=at(paper.densify_until),
        densify_interval=max(every(paper.densify_interval), min(views, paper.densify_interval)), opacity_reset_interval=every(paper.opacity_reset_interval),
        size_prune_from=at(paper.size_prune_from), sh_interval=every(paper.sh_interval),
        distortion_from=at(paper.distortion_from), depth_normal_from=at(paper.depth_normal_from),
        dbscan_at=at(paper.dbscan_at), entropy_until=at(paper.entropy_until),
    )

"""The two-stage run of `ns-train sugar2d`: stage 1, its mesh, then the refinement (stage 2).

Stage 1 is nerfstudio's Trainer unchanged; its AFTER_TRAIN callback writes RUN/stage1_mesh.ply.
RUN/stage_times.json records the wall time of stage-1 training, the stage-1 mesh and stage 2.
Then, unless `stop_after_stage1`, a second, fresh Trainer runs the `sugar2d-refine` method
(its own config.yml, checkpoints and tensorboard events) in RUN/stage2/sugar2d-refine/, reading the
stage-1 mesh from RUN. Building stage 2 fresh (not resuming stage 1's optimizers) keeps clear of
nerfstudio 1.1.5's stale-optimizer resume path. To resume an interrupted stage 2, run
`ns-train sugar2d-refine --data SCENE --pipeline.model.stage1-run RUN --load-dir RUN/stage2/.../nerfstudio_models`.
"""

from __future__ import annotations

import copy
import json
import os
import time
from dataclasses import dataclass, field
from typing import Literal, Optional, Type

from nerfstudio.engine.trainer import Trainer, TrainerConfig
from nerfstudio.utils import writer
from nerfstudio.utils.rich_utils import CONSOLE


@dataclass
class Sugar2DTrainerConfig(TrainerConfig):
    """nerfstudio's trainer config plus the second stage."""

    _target: Type = field(default_factory=lambda: Sugar2DTrainer)
    stop_after_stage1: bool = False  # stop after the stage-1 mesh (no refinement)
    refine_iterations: int = 8000  # paper §2.2: 8k refinement iterations
    refine_target_faces: int = 0  # decimate the stage-1 mesh to this many faces before stage 2 (0 = keep it)
    refine_strict_2d: bool = False  # Table 3: stage 2 with strict 2D surfels instead of thin 3D Gaussians
    refine_strict_2d_regularizers: bool = False  # Table 3: strict 2D plus the 2DGS regularisers
    refine_layer_tolerance_px: float = 0.0  # stage 2's layer_tolerance_px (EWA surface splatting's fuzzy z-buffer, in pixel footprints; 0 = sort order, as the paper)
    refine_vertex_motion: Literal["free", "normal"] = "free"  # stage 2's vertex_motion (SuGaR: free)
    refine_background_mode: Optional[Literal["auto", "fixed", "random"]] = None  # stage 2's background_mode (None = stage 1's; stage 1's "sky" becomes "fixed")
    refine_mask_rgb_loss: Optional[bool] = None  # stage 2's mask_rgb_loss (None = stage 1's)
    refine_surfel_lowpass: Optional[Literal["2dgs", "coverage", "none"]] = None  # strict 2D stage 2's surfel filter (None = stage 1's)


class Sugar2DTrainer(Trainer):
    """Runs stage 1, then a fresh stage-2 trainer in the same run folder."""

    config: Sugar2DTrainerConfig

    def train(self) -> None:
        started = time.time()
        super().train()  # ends with the AFTER_TRAIN callbacks, among them the stage-1 mesh
        times = {"stage1_s": time.time() - started, "stage1_mesh_s": getattr(self.pipeline.model, "mesh_seconds", None)}
        if times["stage1_mesh_s"] is not None:
            times["stage1_train_s"] = times["stage1_s"] - times["stage1_mesh_s"]
        self._write_times(times)
        if self.config.stop_after_stage1:
            return
        if not (self.base_dir / "stage1_mesh.ply").is_file():
            CONSOLE.print("[bold red]stage 2 skipped: stage 1 wrote no mesh (see the message above)")
            return
        stage2 = refine_config_for(self.config)
        stage2.save_config()
        for buffer in (writer.EVENT_WRITERS, writer.EVENT_STORAGE):
            buffer.clear()  # stage 1's writers would receive stage 2's scalars
        started = time.time()
        trainer = stage2.setup(local_rank=self.local_rank, world_size=self.world_size)
        trainer.setup()
        trainer.train()
        times["stage2_s"] = time.time() - started
        self._write_times(times)

    def _write_times(self, times: dict) -> None:
        path = self.base_dir / "stage_times.json"
        tmp = path.with_name(".stage_times.json.tmp")
        tmp.write_text(json.dumps({k: (round(v, 2) if v is not None else None) for k, v in times.items()}, indent=1))
        os.replace(tmp, path)


def refine_config_for(stage1: Sugar2DTrainerConfig) -> TrainerConfig:
    """The sugar2d-refine config for a finished stage-1 run: same data, device, logging and viewer."""
    from sugar2d_method.configs import sugar2d_refine

    cfg = copy.deepcopy(sugar2d_refine.config)
    run = stage1.get_base_dir()
    cfg.output_dir, cfg.experiment_name, cfg.timestamp = run, "stage2", ""
    cfg.data = stage1.data
    cfg.pipeline.datamanager.data = stage1.pipeline.datamanager.data
    cfg.pipeline.datamanager.dataparser = copy.deepcopy(stage1.pipeline.datamanager.dataparser)
    cfg.pipeline.datamanager.camera_res_scale_factor = stage1.pipeline.datamanager.camera_res_scale_factor
    cfg.pipeline.datamanager.dataparser.load_3D_points = False
    cfg.pipeline.model.stage1_run = run
    cfg.machine, cfg.vis, cfg.viewer = stage1.machine, stage1.vis, stage1.viewer
    cfg.max_num_iterations = stage1.refine_iterations
    cfg.pipeline.model.target_faces = stage1.refine_target_faces
    cfg.pipeline.model.keep_seen = bool(stage1.pipeline.model.mesh.keep_seen)
    cfg.pipeline.model.strict_2d = stage1.refine_strict_2d
    cfg.pipeline.model.strict_2d_regularizers = stage1.refine_strict_2d_regularizers
    cfg.pipeline.model.layer_tolerance_px = stage1.refine_layer_tolerance_px
    cfg.pipeline.model.vertex_motion = stage1.refine_vertex_motion
    model1 = stage1.pipeline.model
    for name in ("background_color", "background_mode", "mask_rgb_loss", "mask_boundary_px", "surfel_lowpass", "seed"):  # stage 2 sees the images (and strict 2D the surfels) as stage 1
        override = getattr(stage1, f"refine_{name}", None)
        value = getattr(model1, name) if override is None else override
        if name == "background_mode" and value == "sky":
            value = "fixed"  # stage 2 has no learned sky: its fixed colour, as on any unmasked scene
        setattr(cfg.pipeline.model, name, value)
    return cfg

"""nerfstudio method registrations of sugar2d (configs only)."""

from __future__ import annotations

import copy

from nerfstudio.configs.base_config import MachineConfig, ViewerConfig
from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig
from nerfstudio.engine.optimizers import AdamOptimizerConfig
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
from nerfstudio.engine.trainer import TrainerConfig
from nerfstudio.pipelines.base_pipeline import VanillaPipelineConfig
from nerfstudio.plugins.types import MethodSpecification

from sugar2d_method.checkpoints import allow_numpy_scalars
from sugar2d_method.data.datamanager import Sugar2DDataManagerConfig
from sugar2d_method.device import default_device_type
from sugar2d_method.refine.model import PAPER_ITERATIONS as REFINE_ITERATIONS
from sugar2d_method.refine.model import RefineModelConfig
from sugar2d_method.stage1.model import Sugar2DModelConfig
from sugar2d_method.trainer import Sugar2DTrainerConfig

STAGE1_ITERATIONS = 30000  # paper: 30k iterations of stage 1
allow_numpy_scalars()  # nerfstudio 1.1.5 checkpoints under torch >= 2.6 (see checkpoints.py)


def _adam(lr: float, final: float | None = None, steps: int = STAGE1_ITERATIONS) -> dict:
    """One Adam group (2DGS: eps 1e-15), optionally with 2DGS's exponential position decay."""
    scheduler = ExponentialDecaySchedulerConfig(lr_final=final, max_steps=steps) if final else None
    return {"optimizer": AdamOptimizerConfig(lr=lr, eps=1e-15), "scheduler": scheduler}


def _trainer(cls: type, method: str, iterations: int, datamanager: Sugar2DDataManagerConfig, model, optimizers: dict):
    """A sugar2d TrainerConfig: CPU default, eval images every 500 steps, no eval batches, viewer + tensorboard."""
    return cls(
        method_name=method,
        steps_per_eval_image=500,
        steps_per_eval_batch=0,
        steps_per_save=2000,
        steps_per_eval_all_images=iterations,
        max_num_iterations=iterations,
        mixed_precision=False,
        machine=MachineConfig(device_type=default_device_type()),
        pipeline=VanillaPipelineConfig(datamanager=datamanager, model=model),
        optimizers=optimizers,
        viewer=ViewerConfig(num_rays_per_chunk=1 << 15, quit_on_train_completion=True),
        vis="viewer+tensorboard",
    )


sugar2d = MethodSpecification(
    config=_trainer(
        Sugar2DTrainerConfig, "sugar2d", STAGE1_ITERATIONS,
        Sugar2DDataManagerConfig(dataparser=NerfstudioDataParserConfig(load_3D_points=True), cache_images_type="uint8"),
        Sugar2DModelConfig(),
        # 2DGS learning rates (arguments/__init__.py), one Adam per surfel tensor
        {
            "means": _adam(1.6e-4, final=1.6e-6),
            "features_dc": _adam(2.5e-3),
            "features_rest": _adam(2.5e-3 / 20),
            "opacities": _adam(0.05),
            "scales": _adam(5e-3),
            "quats": _adam(1e-3),
        },
    ),
    description="2D-SuGaR: 2DGS surfels with Metric3D depth/normal priors, TSDF mesh, mesh-Gaussian refinement.",
)

sugar2d_refine = MethodSpecification(
    config=_trainer(
        TrainerConfig, "sugar2d-refine", REFINE_ITERATIONS,
        Sugar2DDataManagerConfig(dataparser=NerfstudioDataParserConfig(load_3D_points=False), cache_images_type="uint8",
                                 load_priors=False),
        RefineModelConfig(),
        # SuGaR refinement learning rates (refine.py); the vertex rate is scaled inside the model
        {
            "vertex_offsets": _adam(1.6e-4, final=1.6e-6, steps=REFINE_ITERATIONS),
            "angles": _adam(1e-3),
            "scales": _adam(5e-3),
            "features_dc": _adam(2.5e-3),
            "features_rest": _adam(2.5e-3 / 20),
            "opacities": _adam(0.05),
        },
    ),
    description="2D-SuGaR stage 2 alone: refine a stage-1 mesh with one thin Gaussian per triangle "
                "(--pipeline.model.stage1-run RUN).",
)


def _variant(method: str, description: str, stop_after_stage1: bool = False, load_priors: bool = True,
             refine_strict_2d: bool = False, refine_strict_2d_regularizers: bool = False,
             **model: object) -> MethodSpecification:
    """An ablation of `sugar2d` by config switches only (paper Tables 2 and 3)."""
    cfg = copy.deepcopy(sugar2d.config)
    cfg.method_name = method
    cfg.stop_after_stage1 = stop_after_stage1
    cfg.refine_strict_2d = refine_strict_2d
    cfg.refine_strict_2d_regularizers = refine_strict_2d_regularizers
    cfg.pipeline.datamanager.load_priors = load_priors
    for key, value in model.items():
        setattr(cfg.pipeline.model, key, value)
    return MethodSpecification(config=cfg, description=description)


# Table 2, cumulative rows: plain 2DGS, + normal init, + normal prior, + depth init (with the DBSCAN
# pruning of its floaters: the full stage 1), + refinement (= sugar2d).
_STAGE1_OFF = {"init_depth_samples": False, "init_normals": False, "lambda_normal_prior": 0.0, "dbscan": False}
sugar2d_2dgs = _variant("sugar2d-2dgs", "Table 2 baseline: plain 2DGS (no priors, no DBSCAN, no refinement), TSDF mesh.",
                        stop_after_stage1=True, load_priors=False, **_STAGE1_OFF)
sugar2d_ni = _variant("sugar2d-ni", "Table 2: 2DGS + normal init (SfM surfels oriented by the prior normals).",
                      stop_after_stage1=True, **{**_STAGE1_OFF, "init_normals": True})
sugar2d_np = _variant("sugar2d-np", "Table 2: 2DGS + normal init + normal prior loss.",
                      stop_after_stage1=True, **{**_STAGE1_OFF, "init_normals": True, "lambda_normal_prior": 0.1})
sugar2d_coarse = _variant("sugar2d-coarse", "Table 2: full stage 1 (+ depth init, DBSCAN pruning unless masks composite the background), its TSDF mesh, no refinement.",
                          stop_after_stage1=True)
# Table 3: refinement variants (relaxed 3D is sugar2d itself)
sugar2d_strict2d = _variant("sugar2d-strict2d", "Table 3: refinement with strict 2D surfels on the triangles.",
                            refine_strict_2d=True)
sugar2d_strict2d_reg = _variant("sugar2d-strict2d-reg",
                                "Table 3: refinement with strict 2D surfels plus the 2DGS depth-normal/distortion terms.",
                                refine_strict_2d=True, refine_strict_2d_regularizers=True)

ABLATIONS = ("sugar2d-2dgs", "sugar2d-ni", "sugar2d-np", "sugar2d-coarse", "sugar2d")  # Table 2 rows, in order
REFINEMENTS = ("sugar2d", "sugar2d-strict2d", "sugar2d-strict2d-reg")  # Table 3 rows

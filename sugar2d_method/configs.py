"""nerfstudio method registrations of sugar2d: the base configs (paper defaults) built here, every
registered method a file of `configs/methods/` applied to one of them (`presets.py`)."""

from __future__ import annotations

from typing import Dict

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
from sugar2d_method.presets import build, load_presets, table_rows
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


def sugar2d_base() -> Sugar2DTrainerConfig:
    """The paper's sugar2d (stages 1 + 2) with its defaults: the base of configs/methods/*.yaml."""
    return _trainer(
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
            "sky": _adam(1e-2),  # background_mode sky only (stage1/sky.py; not in the paper)
        },
    )


def refine_base() -> TrainerConfig:
    """Stage 2 alone with the paper's defaults (SuGaR refinement learning rates)."""
    return _trainer(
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
    )


BASES = {"sugar2d": sugar2d_base, "sugar2d-refine": refine_base}
PRESETS = load_presets()
METHODS: Dict[str, MethodSpecification] = {
    p.name: MethodSpecification(config=build(p, BASES), description=p.description) for p in PRESETS}
ABLATIONS = table_rows(PRESETS, 2)  # Table 2 rows, in order
REFINEMENTS = table_rows(PRESETS, 3)  # Table 3 rows


def entry_point_name(method: str) -> str:
    """The attribute an entry point names for a method: sugar2d-2dgs -> sugar2d_2dgs."""
    return method.replace("-", "_")


def __getattr__(attr: str) -> MethodSpecification:
    """`sugar2d_method.configs:<method with _>`: what the nerfstudio entry points load (pyproject.toml)."""
    for name, spec in METHODS.items():
        if entry_point_name(name) == attr:
            return spec
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r} (methods: {', '.join(METHODS)})")

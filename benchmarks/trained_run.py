"""A trained run for the benchmark diagnostics: its pipeline with the data at the images' full
resolution (a run may train at a lower one)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple


def load_pipeline(load_config: Path):
    """The run's nerfstudio pipeline (`eval_setup` in test mode), cameras at full resolution."""
    from nerfstudio.utils.eval_utils import eval_setup

    def full_resolution(config):
        config.pipeline.datamanager.camera_res_scale_factor = 1.0
        return config

    return eval_setup(load_config, test_mode="test", update_config_callback=full_resolution)[1]


def data_frame(pipeline) -> tuple:
    """The training data's dataparser transform [3,4] (numpy) and scale: nerfstudio's frame from the
    data's original one."""
    outputs = pipeline.datamanager.train_dataset._dataparser_outputs
    return outputs.dataparser_transform.numpy(), float(outputs.dataparser_scale)


class TrainedScene(NamedTuple):
    """A trained run on a sugar2d-synth scene: the scene's transforms.json, its `sugar2d_synth`
    block, its frames by image stem, the run's pipeline (`load_pipeline`) and its `data_frame`."""

    meta: dict
    synth: dict
    frame_of: dict
    pipeline: object
    transform: object
    scale: float


def load_trained_scene(load_config: Path, scene: Path) -> TrainedScene:
    """The scene's metadata and the run's pipeline at full resolution."""
    from sugar2d_method.eval.oracle import load_transforms

    meta = load_transforms(scene)
    pipeline = load_pipeline(load_config)
    return TrainedScene(meta, meta["sugar2d_synth"], {Path(f["file_path"]).stem: f for f in meta["frames"]},
                        pipeline, *data_frame(pipeline))

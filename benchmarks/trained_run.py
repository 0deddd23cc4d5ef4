"""A trained run for the benchmark diagnostics: its pipeline with the data at the images' full
resolution (a run may train at a lower one)."""

from __future__ import annotations

from pathlib import Path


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

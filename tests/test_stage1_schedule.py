"""The stage-1 schedule keeps the paper's proportions for shorter runs."""

from __future__ import annotations

import pytest

from sugar2d_method.stage1.schedule import PaperSchedule, scaled_schedule


def test_paper_schedule_unchanged_at_30k():
    s = scaled_schedule(30000)
    p = PaperSchedule()
    assert (s.densify_from, s.densify_until, s.densify_interval, s.opacity_reset_interval) == (500, 15000, 100, 3000)
    assert (s.sh_interval, s.distortion_from, s.depth_normal_from, s.dbscan_at) == (1000, 3000, 7000, p.dbscan_at)


def test_3000_iterations_keep_proportions():
    s = scaled_schedule(3000)
    assert (s.densify_from, s.densify_until, s.densify_interval) == (50, 1500, 10)
    assert (s.opacity_reset_interval, s.sh_interval, s.distortion_from, s.depth_normal_from, s.dbscan_at) == \
        (300, 100, 300, 700, 700)
    assert scaled_schedule(30).densify_interval == 1


def test_bad_length():
    with pytest.raises(ValueError, match="max_num_iterations"):
        scaled_schedule(0)


def test_densify_window_covers_the_views():
    # a short run averages the densification gradient over one pass of the views, not 3 steps
    assert scaled_schedule(1000).densify_interval == 3
    assert scaled_schedule(1000, views=48).densify_interval == 48
    # never longer than the paper's interval, and a 30k run is the paper's whatever the view count
    assert scaled_schedule(1000, views=500).densify_interval == 100
    assert scaled_schedule(30000, views=64).densify_interval == 100
    assert scaled_schedule(30000, views=500).densify_interval == 100
    assert scaled_schedule(1000, views=48).densify_until == scaled_schedule(1000).densify_until


def _position_optimizers():
    import torch
    from nerfstudio.engine.optimizers import AdamOptimizerConfig, Optimizers
    from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig

    param = torch.nn.Parameter(torch.zeros(3))
    config = {"means": {"optimizer": AdamOptimizerConfig(lr=1.6e-4, eps=1e-15),
                        "scheduler": ExponentialDecaySchedulerConfig(lr_final=1.6e-6, max_steps=30000)}}
    return Optimizers(config, {"means": [param]})


def _lr_at(optimizers, step: int) -> float:
    scheduler = optimizers.schedulers["means"]
    return optimizers.optimizers["means"].param_groups[0]["initial_lr"] * scheduler.lr_lambdas[0](step)


@pytest.mark.parametrize("decay", ["stretched", "cut"])
def test_position_lr_fitted_to_a_short_run(decay):
    from sugar2d_method.stage1.model import rescale_position_lr

    paper = _position_optimizers()
    run = _position_optimizers()
    rescale_position_lr(run, 1000, decay)
    if decay == "stretched":  # the same start and end rates over 1000 steps
        assert _lr_at(run, 0) == pytest.approx(1.6e-4) and _lr_at(run, 1000) == pytest.approx(1.6e-6)
    else:  # the paper's own curve up to step 1000
        for step in (0, 250, 999, 1000):
            assert _lr_at(run, step) == pytest.approx(_lr_at(paper, step), rel=1e-9)
        assert _lr_at(run, 1000) == pytest.approx(1.6e-4 * 100 ** (-1000 / 30000))
    full = _position_optimizers()
    rescale_position_lr(full, 30000, decay)  # a 30k run keeps the paper's schedule
    assert _lr_at(full, 30000) == pytest.approx(1.6e-6)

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

"""Border depth that few views confirm: left out of the fusion (mesh/border.py)."""

from __future__ import annotations

import numpy as np
import pytest

from sugar2d_method.mesh.border import agreeing_views, border_band, drop_unconfirmed_border
from sugar2d_method.mesh.extract import MeshExtractionConfig, fuse_and_clean
from sugar2d_method.mesh.tsdf import TSDFSettings

W, H, F = 64, 48, 40.0
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # OpenCV camera axes (columns) looking down -z


GROUND = 0.007  # the ground's height z, off the TSDF's voxel grid


def ground_view(x: float, y: float, height: float = 2.0):
    """A camera at (x, y, height) looking straight down at the ground z = GROUND: (depth, rgb, K, w2c)."""
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = DOWN, (x, y, height)
    depth = np.full((H, W), height - GROUND, dtype=np.float32)  # a fronto-parallel plane: the z-depth is the height above it
    return depth, np.full((H, W, 3), 128, np.uint8), K, np.linalg.inv(c2w)


def lipped(view, cols: int = 6, rise: float = 0.25):
    """`view` with its depth rising towards its left edge over `cols` columns (a lip: up to `rise` of
    the depth nearer the camera at the edge), as surfels that nothing else constrains there do."""
    depth = view[0].copy()
    ramp = np.clip(1 - np.arange(W) / cols, 0, None)  # 1 at the edge, 0 from `cols` on
    depth *= (1 - rise * ramp)[None, :]
    return (depth, *view[1:])


def scene():
    """View 0 apart on the left, its left strip seen by no other view; four views to its right see its
    right strip."""
    return [lipped(ground_view(-1.5, 0.0))] + [ground_view(x, y) for x in (0.0, 0.5) for y in (-0.2, 0.2)]


def test_the_band_is_a_fraction_of_the_shorter_side():
    band = border_band(48, 64, 0.1)  # 4.8 px: rows/cols 0-4 from each edge
    assert band[4, 30] and band[30, 4] and band[43, 30] and band[30, 59]
    assert not band[5, 30] and not band[30, 5] and not band[42, 30] and not band[30, 58]
    assert not border_band(48, 64, 0.0).any()


def test_other_views_confirm_a_point_only_where_their_depth_agrees():
    views = scene()
    rows, cols = np.array([24, 24]), np.array([62, 2])  # view 0's right strip (the others see it), its left lip
    np.testing.assert_array_equal(agreeing_views(views, 0, rows, cols, tol=0.05), [4, 0])
    moved = [views[0]] + [(v[0] * 1.1, *v[1:]) for v in views[1:]]  # the others see the ground 10% deeper
    np.testing.assert_array_equal(agreeing_views(moved, 0, rows, cols, tol=0.05), [0, 0])


def test_unconfirmed_border_depth_is_dropped_and_the_rest_kept():
    views = scene()
    out = drop_unconfirmed_border(views, 0.1, 3, tol=0.05)
    depth0 = out[0][0]
    band = border_band(H, W, 0.1)
    assert (depth0[:, :5] == 0).all()  # the lip's border columns: no other view sees them
    np.testing.assert_array_equal(depth0[~band], views[0][0][~band])  # never inside the band
    assert (depth0[20:28, 59:] > 0).all()  # the right strip: four other views confirm it
    assert (views[0][0][:, :5] > 0).all()  # the input is not modified
    for kept, view in zip(out[1:], views[1:]):  # the others: their inner pixels as they were
        np.testing.assert_array_equal(kept[0][~band], view[0][~band])
    assert drop_unconfirmed_border(views, 0.0, 3, tol=0.05)[0][0] is views[0][0]
    with pytest.raises(ValueError, match="mesh.border: expected a fraction"):
        drop_unconfirmed_border(views, 0.5, 3, tol=0.05)
    with pytest.raises(ValueError, match="mesh.border_min_views: expected at least 1"):
        drop_unconfirmed_border(views, 0.1, 0, tol=0.05)


def test_the_fused_ground_has_no_lip_with_the_border_check():
    settings = TSDFSettings(voxel_size=0.02, sdf_trunc=0.08, depth_trunc=5.0, weight_threshold=0.5)
    vertices = {}
    for border in (None, 0.1):
        cfg = MeshExtractionConfig(border=border, border_min_views=3)
        vertices[border] = np.asarray(fuse_and_clean(iter(scene()), settings, cfg).vertices) - [0, 0, GROUND]
    assert vertices[None][:, 2].max() > 0.05  # the lip along view 0's left edge
    assert np.abs(vertices[0.1][:, 2]).max() < 0.01  # a flat ground ...
    assert vertices[0.1][:, 0].min() < -2.6  # ... that still reaches as far as view 0's inner pixels see


def test_the_export_follows_the_runs_border_unless_told():
    from sugar2d_method.cli.export import follow_run
    from sugar2d_method.stage1.model import Sugar2DModelConfig

    run = Sugar2DModelConfig(mesh=MeshExtractionConfig(border=0.08, border_min_views=4))
    unset = MeshExtractionConfig()
    follow_run(unset, run, refined=False)
    assert (unset.border, unset.border_min_views) == (0.08, 4)
    told = MeshExtractionConfig(border=0.0)
    follow_run(told, run, refined=False)
    assert told.border == 0.0
    plain = MeshExtractionConfig()
    follow_run(plain, Sugar2DModelConfig(), refined=False)
    assert not plain.border  # 2DGS's fusion: no border check


def test_a_bad_border_is_refused_before_training():
    import torch
    from nerfstudio.data.scene_box import SceneBox

    from sugar2d_method.stage1.model import Sugar2DModelConfig

    with pytest.raises(ValueError, match="mesh.border: expected a fraction"):
        Sugar2DModelConfig(mesh=MeshExtractionConfig(border=0.6)).setup(
            scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=1,
            metadata={"prior_views": lambda: []}, seed_points=(torch.zeros(10, 3), torch.zeros(10, 3)))

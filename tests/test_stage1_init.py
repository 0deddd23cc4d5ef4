"""Prior-guided initialisation: sampling statistics, cap, back-projection and orientation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rasterizer_cuda.reference.common import quat_to_rotmat
from sugar2d_method.data.datamanager import PriorView
from sugar2d_method.stage1.curvature import normal_curvature
from sugar2d_method.stage1.init import (CHORD_MIN_CURVATURE, EDGE_JUMP, EDGE_RADIUS, LOCAL_RADIUS, backproject, depth_edges, knn_scales,
                                        neighbour_correction, photometric_correction, photometric_search, prior_init,
                                        quats_from_normals, sample_centre_pixels, sample_curvature_pixels)
from tests.helpers import look_at_c2w_gl, sphere_on_a_wall, sphere_view

FLIP = np.diag([1.0, -1.0, -1.0, 1.0])


def _view(w=80, h=60, depth=2.0, seed=0) -> PriorView:
    rng = np.random.default_rng(seed)
    K = np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])
    c2w = look_at_c2w_gl(rng.normal(size=3) * 0.3 + np.array([0, -3.0, 1.0])) @ FLIP
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = -1.0  # facing the camera
    return PriorView(K=K, c2w=c2w, image=rng.uniform(size=(h, w, 3)).astype(np.float32),
                     depth=np.full((h, w), depth, np.float32), normal=normal, mask=None)


def test_centre_sampling_count_and_fraction():
    rng = np.random.default_rng(0)
    rows, cols = sample_centre_pixels(200, 100, 40000, None, rng)
    assert len(rows) == 40000
    assert rows.min() >= 0 and rows.max() < 100 and cols.min() >= 0 and cols.max() < 200
    centre = (np.abs(cols + 0.5 - 100) < 50) & (np.abs(rows + 0.5 - 50) < 25)
    assert centre.mean() == pytest.approx(0.5, abs=0.015)
    assert abs(cols.mean() - 99.5) < 1.0 and abs(rows.mean() - 49.5) < 0.5


def test_centre_sampling_respects_valid_pixels():
    valid = np.zeros((60, 80), bool)
    valid[:, 40:] = True
    rows, cols = sample_centre_pixels(80, 60, 500, valid, np.random.default_rng(1))
    assert len(rows) == 500 and (cols >= 40).all()
    none = sample_centre_pixels(80, 60, 500, np.zeros((60, 80), bool), np.random.default_rng(1))
    assert len(none[0]) == 0


def test_backprojection_reprojects_to_the_pixel_at_the_prior_depth():
    view = _view(depth=2.5)
    rows, cols = np.array([0, 10, 59]), np.array([0, 33, 79])
    world, normals = backproject(view, rows, cols)
    cam = (world - view.c2w[:3, 3]) @ view.c2w[:3, :3]
    np.testing.assert_allclose(cam[:, 2], 2.5)
    pix = cam @ view.K.T
    np.testing.assert_allclose(pix[:, 0] / pix[:, 2], cols + 0.5, atol=1e-9)
    np.testing.assert_allclose(pix[:, 1] / pix[:, 2], rows + 0.5, atol=1e-9)
    np.testing.assert_allclose(normals, np.repeat(-view.c2w[None, :3, 2], 3, axis=0), atol=1e-6)


def test_cap_keeps_sfm_points_and_fills_with_depth_samples():
    views = [_view(seed=i) for i in range(3)]
    sfm = np.random.default_rng(0).normal(size=(500, 3))
    init = prior_init(views, sfm, np.full((500, 3), 0.5), per_image=1000, max_points=2000, use_depth=True,
                      use_normals=True)
    assert len(init.means) == 2000  # min(2000, 1000 x 3)
    np.testing.assert_array_equal(init.means[:500], sfm)
    assert np.isfinite(init.normals[500:]).all()  # SfM rows: oriented only where a view sees them
    init = prior_init(views, sfm, np.full((500, 3), 0.5), per_image=100, max_points=75000, use_depth=True,
                      use_normals=False)
    assert len(init.means) == 300  # min(75000, 100 x 3): SfM 500 alone exceed it
    assert init.normals is None
    init = prior_init(views, sfm, np.full((500, 3), 0.5), per_image=1000, max_points=75000, use_depth=False,
                      use_normals=False)
    assert len(init.means) == 500 and init.normals is None


def test_sfm_points_are_oriented_by_the_views_that_see_them():
    """Normal init without depth samples (Table 2's "+ normal init"): SfM points on the prior surface
    get its world normal; points off it (not what any view sees there) or outside every view get none."""
    views = [_view(seed=i) for i in range(2)]
    rows, cols = np.array([10, 30, 50]), np.array([5, 40, 70])
    on_surface, world_n = backproject(views[0], rows, cols)
    behind = on_surface + 0.5 * (on_surface - views[0].c2w[:3, 3])  # occluded: 50 % deeper than the prior
    far_away = np.array([[100.0, 100.0, 100.0]])
    sfm = np.concatenate([on_surface, behind, far_away])
    init = prior_init(views, sfm, np.full((len(sfm), 3), 0.5), per_image=1000, max_points=75000,
                      use_depth=False, use_normals=True)
    assert len(init.means) == len(sfm)
    np.testing.assert_allclose(init.normals[:3], world_n / np.linalg.norm(world_n, axis=1, keepdims=True), atol=0.05)
    assert np.isnan(init.normals[3:]).all()


def test_samples_lie_on_the_prior_surface_with_the_image_colour():
    view = _view(depth=2.0)
    init = prior_init([view], np.zeros((0, 3)), np.zeros((0, 3)), per_image=200, max_points=75000,
                      use_depth=True, use_normals=True)
    cam = (init.means - view.c2w[:3, 3]) @ view.c2w[:3, :3]
    np.testing.assert_allclose(cam[:, 2], 2.0, atol=1e-9)
    pix = cam @ view.K.T
    cols, rows = (pix[:, 0] / pix[:, 2] - 0.5).round().astype(int), (pix[:, 1] / pix[:, 2] - 0.5).round().astype(int)
    np.testing.assert_allclose(init.colors, view.image[rows, cols], atol=1e-6)


def test_orientation_from_normals():
    normals = np.random.default_rng(2).normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals[0] = [1.0, 0, 0]
    normals[1] = [0, 0, -1.0]
    R = quat_to_rotmat(torch.tensor(quats_from_normals(normals))).numpy()
    np.testing.assert_allclose(R[:, :, 2], normals, atol=1e-6)
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)


def test_knn_scales_are_the_mean_neighbour_distance():
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [10, 10, 10]])
    s = knn_scales(pts)
    assert s[0] == pytest.approx(1.0)  # 3 neighbours at distance 1


def test_sfm_local_correction_puts_samples_on_the_sfm_surface():
    # the prior says 2.0 everywhere; the true surface (where the SfM points are) tilts by ±5% across the
    # image, the smooth kind of error a per-image scale cannot remove
    view = _view(depth=2.0)
    h, w = view.depth.shape
    true_z = lambda cols: 2.0 * (1 + 0.1 * (cols + 0.5 - w / 2) / w)  # noqa: E731
    rng = np.random.default_rng(3)
    rows, cols = rng.integers(0, h, 400), rng.integers(0, w // 2, 400)  # SfM points on the left half only
    pix = np.stack([cols + 0.5, rows + 0.5, np.ones(400)], -1)
    sfm = ((pix @ np.linalg.inv(view.K).T) * true_z(cols)[:, None]) @ view.c2w[:3, :3].T + view.c2w[:3, 3]
    fixed = prior_init([view], sfm, np.full((400, 3), 0.5), per_image=1000, max_points=75000, use_depth=True,
                       use_normals=False, correction="sfm-local")
    paper = prior_init([view], sfm, np.full((400, 3), 0.5), per_image=1000, max_points=75000, use_depth=True,
                       use_normals=False)
    for init, err_left in ((fixed, 0.004), (paper, None)):
        cam = (init.means[400:] - view.c2w[:3, 3]) @ view.c2w[:3, :3]
        u = cam[:, 0] / cam[:, 2] * view.K[0, 0] + view.K[0, 2] - 0.5
        left = u < w / 2 - 8  # well inside the SfM half
        rel = np.abs(cam[:, 2] / true_z(u) - 1)
        if err_left is None:
            assert rel[left].max() > 0.03  # the paper's samples keep the prior's error
            np.testing.assert_allclose(cam[:, 2], 2.0, atol=1e-9)
        else:
            assert rel[left].max() < err_left
            far_right = u > w / 2 + LOCAL_RADIUS * w + 2  # no SfM point near: the fitted scale stays
            np.testing.assert_allclose(cam[far_right, 2], 2.0, atol=1e-9)
    with pytest.raises(ValueError, match="init_depth_correction"):
        prior_init([view], sfm, np.full((400, 3), 0.5), per_image=10, max_points=100, use_depth=True,
                   use_normals=False, correction="mvs")


def _plane_view(centre: np.ndarray, error: tuple, w=80, h=60, seed=0, textured=False) -> PriorView:
    """A camera at `centre` looking at the origin, over the ground plane z = 0, with a prior depth
    off by the smooth per-view error (1 + a + b x/w + c y/h), a = error. The image is per-view noise,
    or with `textured` the photo of a smooth texture on the plane (and the prior normal is the plane's)."""
    K = np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])
    c2w = look_at_c2w_gl(centre) @ FLIP
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([x, y, np.ones_like(x)], -1) @ np.linalg.inv(K).T @ c2w[:3, :3].T  # world directions, z-depth 1
    depth = -c2w[2, 3] / rays[..., 2]  # where the ray meets z = 0
    a, b, c = error
    prior = depth * (1 + a + b * (x / w - 0.5) + c * (y / h - 0.5))
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = -1.0
    image = np.random.default_rng(seed).uniform(size=(h, w, 3)).astype(np.float32)
    if textured:
        hit = c2w[:3, 3] + rays * depth[..., None]
        freq = np.random.default_rng(99).normal(size=(12, 2)) * 8.0  # the same texture in every view
        phase = np.random.default_rng(98).uniform(0, 2 * np.pi, 12)
        grey = 0.5 + 0.4 * np.sin(hit[..., :2] @ freq.T + phase).mean(-1)
        image = np.repeat(grey[..., None], 3, -1).astype(np.float32)
        normal[:] = (c2w[:3, :3].T @ np.array([0.0, 0.0, 1.0])).astype(np.float32)  # faces the camera (above the plane)
    return PriorView(K=K, c2w=c2w, image=image, depth=prior.astype(np.float32), normal=normal, mask=None)


def test_multiview_correction_fuses_the_views_and_drops_what_none_confirms():
    rng = np.random.default_rng(5)
    errors = rng.uniform(-0.04, 0.04, (12, 3))
    errors[:, 0] -= errors[:, 0].mean()  # the per-image scale fit (to SfM) leaves no error common to all views
    views = []
    for k in range(12):
        az = 2 * np.pi * k / 12
        centre = np.array([1.5 * np.cos(az), 1.5 * np.sin(az), 2.5])
        views.append(_plane_view(centre, tuple(errors[k]), seed=k))
    views[0].depth[20:40, 30:50] *= 1.3  # a patch behind the ground (an edge blurred towards the background)
    kwargs = dict(per_image=1000, max_points=75000, use_depth=True, use_normals=False)
    paper = prior_init(views, np.zeros((0, 3)), np.zeros((0, 3)), **kwargs)
    fused = prior_init(views, np.zeros((0, 3)), np.zeros((0, 3)), correction="multiview", **kwargs)
    height = lambda init: np.abs(init.means[:, 2])  # noqa: E731  (distance to the true surface)
    assert np.median(height(paper)) > 0.02 and height(paper).max() > 0.5  # the priors' error, and the patch
    assert np.median(height(fused)) < np.median(height(paper)) / 3  # the views' errors average out
    assert height(fused).max() < 0.3  # nothing from the patch (its samples lie 0.5-0.8 below): no view confirms it, all of them see it
    assert len(paper.means) - 600 < len(fused.means) < len(paper.means)  # few samples dropped beside the patch


def _textured_plane_ring(rng: np.random.Generator) -> list:
    """12 cameras in a ring over the textured ground plane, each prior off by its own smooth error
    (the per-image scale fit leaves no error common to all views)."""
    errors = rng.uniform(-0.04, 0.04, (12, 3))
    errors[:, 0] -= errors[:, 0].mean()
    return [_plane_view(np.array([1.5 * np.cos(az), 1.5 * np.sin(az), 2.5]), tuple(errors[k]), seed=k, textured=True)
            for k, az in enumerate(2 * np.pi * np.arange(12) / 12)]


def test_photometric_correction_puts_textured_samples_on_the_surface_and_keeps_the_rest():
    views = _textured_plane_ring(np.random.default_rng(6))
    kwargs = dict(per_image=300, max_points=75000, use_depth=True, use_normals=False)
    paper = prior_init(views, np.zeros((0, 3)), np.zeros((0, 3)), **kwargs)
    photo = prior_init(views, np.zeros((0, 3)), np.zeros((0, 3)), correction="photometric", **kwargs)
    height = lambda init: np.abs(init.means[:, 2])  # noqa: E731  (distance to the true surface)
    assert np.median(height(paper)) > 0.02
    assert np.median(height(photo)) < np.median(height(paper)) / 5  # the photos place them, not the priors
    assert len(photo.means) == len(paper.means)  # nothing dropped
    for view in views:  # a textureless surface: the photos cannot decide, the samples keep their prior depth
        view.image[:] = 0.5
    flat = prior_init(views, np.zeros((0, 3)), np.zeros((0, 3)), correction="photometric", **kwargs)
    np.testing.assert_allclose(flat.means, paper.means)


def test_drop_unconfirmed_drops_the_textured_samples_the_photos_reject_and_keeps_the_textureless():
    rng = np.random.default_rng(7)
    views = _textured_plane_ring(rng)
    views[0].image[5:25, 5:35] = rng.uniform(size=(20, 30, 1))  # texture no other view sees (a highlight, an occluder)
    views[0].image[35:55, 45:75] = 0.5  # textureless: no photo can judge it
    rows, cols = [a.ravel() for a in np.mgrid[8:22:2, 8:32:2]]  # inside the rejected texture
    flat_rows, flat_cols = [a.ravel() for a in np.mgrid[38:52:2, 48:72:2]]  # inside the textureless patch
    good_rows, good_cols = [a.ravel() for a in np.mgrid[30:50:2, 10:30:2]]  # the plane every view sees
    for drop in (False, True):
        noise = photometric_correction(views, 0, rows, cols, drop_unconfirmed=drop)
        flat = photometric_correction(views, 0, flat_rows, flat_cols, drop_unconfirmed=drop)
        good = photometric_correction(views, 0, good_rows, good_cols, drop_unconfirmed=drop)
        if drop:  # the rejected texture's samples go ...
            assert np.isnan(noise).mean() > 0.8
        else:  # ... or keep their prior depth
            assert np.isfinite(noise).all()
        np.testing.assert_array_equal(flat, 1.0)  # the textureless keep their prior depth either way
        assert np.isfinite(good).mean() > 0.95 and (good != 1.0).mean() > 0.9  # moved by the photos
    kwargs = dict(per_image=1000, max_points=75000, use_depth=True, use_normals=False, correction="photometric")
    kept = prior_init(views, np.zeros((0, 3)), np.zeros((0, 3)), **kwargs)
    dropped = prior_init(views, np.zeros((0, 3)), np.zeros((0, 3)), drop_unconfirmed=True, **kwargs)
    assert len(kept.means) - 400 < len(dropped.means) < len(kept.means) - 50  # view 0's rejected samples


def test_a_stricter_sweep_moves_only_the_samples_whose_match_reaches_its_ncc():
    views = _textured_plane_ring(np.random.default_rng(8))
    rows, cols = [a.ravel() for a in np.mgrid[6:58:3, 6:78:3]]
    factor, score = photometric_search(views, 0, rows, cols)
    threshold = float(np.quantile(score[score > -1], 0.5))  # half the textured samples fall short of it
    strict = photometric_correction(views, 0, rows, cols, min_ncc=threshold)
    np.testing.assert_array_equal(strict, np.where(score >= threshold, factor, 1.0))
    assert 0.3 < (strict != 1.0).mean() < 0.7
    dropped = photometric_correction(views, 0, rows, cols, drop_unconfirmed=True, min_ncc=threshold)
    assert np.isnan(dropped[(score > -1) & (score < threshold)]).all()
    with pytest.raises(ValueError, match="init_sweep_min_ncc: expected a mean NCC in"):
        prior_init(views, np.zeros((0, 3)), np.zeros((0, 3)), per_image=10, max_points=100, use_depth=True,
                   use_normals=False, correction="photometric", sweep_min_ncc=1.5)


def test_unmoved_samples_take_the_correction_of_the_moved_samples_beside_them():
    """A textureless disc on the textured ground (plain in every view): its samples keep the prior's
    smooth error unless they take the correction of the moved samples around them; nothing else changes."""
    from scipy.ndimage import maximum_filter

    views = _textured_plane_ring(np.random.default_rng(9))
    for view in views:
        x, y = np.meshgrid(np.arange(80) + 0.5, np.arange(60) + 0.5)
        rays = np.stack([x, y, np.ones_like(x)], -1) @ np.linalg.inv(view.K).T @ view.c2w[:3, :3].T
        hit = view.c2w[:3, 3] + rays * (-view.c2w[2, 3] / rays[..., 2])[..., None]  # on the plane z = 0
        view.image[np.linalg.norm(hit[..., :2], axis=-1) < 0.6] = 0.5
    rows, cols = [a.ravel() for a in np.mgrid[2:58:2, 2:78:2]]
    flat = (maximum_filter(np.abs(views[0].image[..., 0] - 0.5), size=7) == 0)[rows, cols]  # no texture in the 7x7 patch
    kept = photometric_correction(views, 0, rows, cols)
    filled = photometric_correction(views, 0, rows, cols, fill="neighbours")
    np.testing.assert_array_equal(kept[flat], 1.0)
    moved = kept != 1.0
    np.testing.assert_array_equal(filled[moved], kept[moved])
    world = backproject(views[0], rows, cols)[0]
    camera = views[0].c2w[:3, 3]
    height = lambda f: np.abs((camera + f[:, None] * (world - camera))[:, 2])  # noqa: E731  (distance to the plane)
    reached = flat & (filled != 1.0)
    assert reached.sum() > 0.5 * flat.sum()  # the patch's inner samples lie within LOCAL_RADIUS of moved ones
    assert np.median(height(filled)[reached]) < np.median(height(kept)[reached]) / 3
    with pytest.raises(ValueError, match="init_sweep_fill: expected 'prior' or 'neighbours'"):
        photometric_correction(views, 0, rows, cols, fill="sfm")


def test_the_neighbours_correction_stays_on_the_samples_own_surface():
    """Moved samples on a near surface (depth 1, factor 1.05) correct the unmoved ones on it, not those
    on a surface behind it (depth 1.5) or farther than LOCAL_RADIUS away."""
    depth = np.ones((60, 80), np.float32)
    depth[:, 40:] = 1.5
    rows, cols = [a.ravel() for a in np.mgrid[0:60:2, 0:80:2]]
    anchors = (cols < 40) & (rows < 30)
    factor = np.where(anchors, 1.05, 0.7)  # the unmoved samples' own factors must not count
    out = neighbour_correction(depth, rows, cols, anchors, factor)
    near = ~anchors & (cols < 40) & (rows <= 32)  # 2-4 px below the nearest moved samples
    np.testing.assert_allclose(out[near], 1.05)
    np.testing.assert_array_equal(out[cols >= 40], 1.0)  # behind the jump (log 1.5 > EDGE_JUMP)
    np.testing.assert_array_equal(out[rows > 30 + LOCAL_RADIUS * 80], 1.0)
    assert np.log(1.5) > EDGE_JUMP
    np.testing.assert_array_equal(neighbour_correction(depth, rows, cols, np.zeros_like(anchors), factor), 1.0)


def test_the_chord_patch_removes_the_plane_sweeps_depth_bias_on_a_curved_surface():
    """Exact priors on a sphere 20 px in curvature radius: the planar patch's outer pixels lie behind
    the tangent plane, so the best plane sits behind the surface; the chords follow it."""
    from scipy.ndimage import binary_erosion

    views = [sphere_view(np.array([2.0 * np.cos(a), 2.0 * np.sin(a), 0.6 + 0.3 * (k % 2)]))
             for k, a in enumerate(np.linspace(0, 2 * np.pi, 12, endpoint=False))]
    offsets = {}
    for surface in ("plane", "chord", "auto"):
        found = []
        for i, view in enumerate(views):
            inner = binary_erosion(view.depth > 0, iterations=8)
            rows, cols = sample_centre_pixels(64, 48, 200, inner, np.random.default_rng(i))
            factor, score = photometric_search(views, i, rows, cols, surface)
            found.append(np.log(factor[score >= 0.5]) * view.K[0, 0])  # depth error in pixel footprints
        offsets[surface] = np.concatenate(found)
    assert len(offsets["chord"]) > 1500
    np.testing.assert_array_equal(offsets["auto"], offsets["chord"])  # curved everywhere: chords everywhere
    assert np.median(offsets["plane"]) > 0.3  # the plane sweep's bias: behind the surface
    assert abs(np.median(offsets["chord"])) < 0.2 and abs(np.median(offsets["chord"])) < np.median(offsets["plane"]) / 3
    with pytest.raises(ValueError, match="init_sweep_surface"):
        photometric_search(views, 0, rows, cols, "prior")


def test_the_auto_patch_keeps_the_plane_where_the_prior_normals_do_not_curve():
    """On a plane whose prior normals carry a little noise the auto patch is the plane's, sample for
    sample (the chords would follow the noise)."""
    views = _textured_plane_ring(np.random.default_rng(10))
    rng = np.random.default_rng(11)
    for view in views:
        noisy = view.normal + rng.normal(scale=0.05, size=view.normal.shape)
        view.normal[:] = noisy / np.linalg.norm(noisy, axis=-1, keepdims=True)
    rows, cols = [a.ravel() for a in np.mgrid[6:58:3, 6:78:3]]
    flat = normal_curvature(views[0].normal, np.ones(views[0].depth.shape, bool))[rows, cols] < CHORD_MIN_CURVATURE
    assert flat.mean() > 0.95
    plane, auto = photometric_search(views, 0, rows, cols, "plane"), photometric_search(views, 0, rows, cols, "auto")
    np.testing.assert_array_equal(auto[0][flat], plane[0][flat])
    np.testing.assert_array_equal(auto[1][flat], plane[1][flat])


def test_curvature_weighting_draws_more_of_the_samples_on_the_curved_surface():
    view, sphere = sphere_on_a_wall(noise=0.1)
    valid = view.depth > 0
    valid[:, :10] = False  # no prior there
    kappa = normal_curvature(view.normal, valid)
    rows, cols = sample_curvature_pixels(96, 72, 4000, valid, kappa, np.random.default_rng(0))
    assert len(rows) == 4000 and valid[rows, cols].all()
    centre = sample_centre_pixels(96, 72, 4000, valid, np.random.default_rng(0))
    assert sphere[rows, cols].mean() > sphere[centre].mean() + 0.1
    flat = sample_curvature_pixels(96, 72, 4000, valid, np.zeros_like(kappa), np.random.default_rng(0))
    assert abs(sphere[flat].mean() - sphere[centre].mean()) < 0.03  # no curvature: the centred weights
    init = prior_init([view], np.zeros((0, 3)), np.zeros((0, 3)), per_image=500, max_points=75000, use_depth=True,
                      use_normals=True, weighting="curvature")
    assert len(init.means) == 500
    with pytest.raises(ValueError, match="init_sample_weighting"):
        prior_init([view], np.zeros((0, 3)), np.zeros((0, 3)), per_image=500, max_points=75000, use_depth=True,
                   use_normals=True, weighting="edges")


def test_skip_depth_edges_draws_no_sample_beside_a_jump_of_the_prior_depth():
    view = _plane_view(np.array([1.5, 0.0, 2.5]), (0.0, 0.0, 0.0))  # a slanted plane: smooth, kept
    view.depth[20:40, 30:50] *= 1.3  # an occlusion edge
    view.depth[:8] = 0.0  # no prior there (e.g. sky)
    band = np.zeros(view.depth.shape, bool)
    band[20 - EDGE_RADIUS:40 + EDGE_RADIUS, 30 - EDGE_RADIUS:50 + EDGE_RADIUS] = True
    band[20 + EDGE_RADIUS:40 - EDGE_RADIUS, 30 + EDGE_RADIUS:50 - EDGE_RADIUS] = False
    band[:8 + EDGE_RADIUS] = True
    np.testing.assert_array_equal(depth_edges(view.depth), band)
    kwargs = dict(per_image=1000, max_points=75000, use_depth=True, use_normals=False)

    def pixels(init):
        cam = (init.means - view.c2w[:3, 3]) @ view.c2w[:3, :3]
        uv = cam @ view.K.T
        return (uv[:, 1] / uv[:, 2]).astype(int), (uv[:, 0] / uv[:, 2]).astype(int)

    paper = prior_init([view], np.zeros((0, 3)), np.zeros((0, 3)), **kwargs)
    skipped = prior_init([view], np.zeros((0, 3)), np.zeros((0, 3)), skip_depth_edges=True, **kwargs)
    assert band[pixels(paper)].sum() > 100  # the paper draws beside the edge ...
    assert len(skipped.means) == 1000 and not band[pixels(skipped)].any()  # ... this draws elsewhere instead

"""Multi-view photometric consistency (stage1/multiview.py) on an analytic textured plane."""

import numpy as np
import pytest
import torch

from sugar2d_method.stage1.multiview import TrainingViews, multiview_ncc_loss, patch_ncc, textured_pixels

W, H, F = 96, 72, 90.0


def texture(x, y):
    """A band-limited pattern on the plane z = 0 (periods of several pixels at the cameras' distance)."""
    return 0.5 + 0.2 * np.sin(7.0 * x + 1.0) * np.cos(5.0 * y) + 0.15 * np.sin(11.0 * x - 9.0 * y)


def look_at(centre, target):
    """c2w [4,4] (OpenCV axes) at `centre` looking at `target`."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([x, y, z], 1)
    c2w[:3, 3] = centre
    return c2w


K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])


def render_plane(c2w):
    """Grey photo [H,W,3], z-depth [H,W] and camera-frame normal [H,W,3] of the plane z = 0."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u)], -1)  # camera frame, z = 1
    world = rays @ c2w[:3, :3].T
    t = -c2w[2, 3] / world[..., 2]
    p = c2w[:3, 3] + world * t[..., None]
    grey = texture(p[..., 0], p[..., 1])
    normal_w = np.array([0.0, 0.0, np.sign(c2w[2, 3])])  # faces the camera
    normal_c = np.broadcast_to(c2w[:3, :3].T @ normal_w, (H, W, 3))
    return np.repeat(grey[..., None], 3, -1).astype(np.float32), t.astype(np.float32), normal_c.astype(np.float32)


@pytest.fixture(scope="module")
def scene():
    target = np.zeros(3)
    c2ws = [look_at(np.array([0.3 * i, 0.2 * (i % 2), 3.0]), target) for i in range(-2, 3)]
    renders = [render_plane(c) for c in c2ws]
    views = TrainingViews.from_arrays([r[0] for r in renders], [K] * len(c2ws), c2ws)
    return views, renders


def loss_at(scene, factor, index=2, surface="plane"):
    views, renders = scene
    _, depth, normal = renders[index][:3]
    alpha = torch.from_numpy(renders[index][3]).float()[..., None] if len(renders[index]) > 3 else torch.ones(H, W, 1)
    d = torch.tensor(factor, requires_grad=True)
    loss = multiview_ncc_loss(torch.from_numpy(depth)[..., None] * d, torch.from_numpy(normal), alpha, index, views,
                              5000, torch.Generator().manual_seed(0), surface)
    loss.backward()
    return float(loss.detach()), float(d.grad)


@pytest.mark.parametrize("surface", ["plane", "depth"])
def test_loss_lowest_on_the_true_surface(scene, surface):
    true, _ = loss_at(scene, 1.0, surface=surface)
    assert true < 1e-4  # the photos agree there
    for near, far in ((0.99, 0.97), (1.01, 1.03)):  # 1% of the depth: 0.1-0.2 px of parallax
        assert loss_at(scene, far, surface=surface)[0] > 3 * loss_at(scene, near, surface=surface)[0] > 10 * true


@pytest.mark.parametrize("surface", ["plane", "depth"])
def test_gradient_pulls_the_depth_back(scene, surface):
    assert loss_at(scene, 1.01, surface=surface)[1] > 0  # too deep: the loss falls as the depth shrinks
    assert loss_at(scene, 0.99, surface=surface)[1] < 0


SPHERE = 1.0


def render_sphere(c2w):
    """Photo, z-depth, camera-frame normal and hit mask of a textured sphere of radius SPHERE at the origin."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u)], -1)
    world, o = rays @ c2w[:3, :3].T, c2w[:3, 3]
    a, b, c = (world * world).sum(-1), 2 * (world @ o), o @ o - SPHERE**2
    disc = b * b - 4 * a * c
    hit = disc > 0
    t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)  # z-depth: the rays have z = 1
    p = o + world * t[..., None]
    grey = np.where(hit, 0.5 + 0.2 * np.sin(9 * p[..., 0] + 1) * np.cos(8 * p[..., 1] + 2 * p[..., 2])
                    + 0.15 * np.sin(13 * p[..., 2] - 7 * p[..., 0]), 0.1)
    normal = (p / SPHERE) @ c2w[:3, :3]
    return (np.repeat(grey[..., None], 3, -1).astype(np.float32), t.astype(np.float32), normal.astype(np.float32), hit)


def test_the_rendered_depth_patch_is_unbiased_on_a_sphere_the_plane_is_not():
    """A plane tangent at the pixel lies behind a convex surface around it, so the plane's patch
    matches best with the surface pushed back (about 0.2-0.4 px here, 30 px curvature radius); the
    patch at the rendered depth of each of its pixels matches best at the true depth."""
    c2ws = [look_at(np.array([0.4 * i, 0.25 * (i % 2), 3.0]), np.zeros(3)) for i in range(-2, 3)]
    renders = [render_sphere(c) for c in c2ws]
    scene = (TrainingViews.from_arrays([r[0] for r in renders], [K] * len(c2ws), c2ws), renders)
    factors = [0.998, 0.999, 1.0, 1.001, 1.002, 1.003, 1.004, 1.005, 1.006]
    best = {s: factors[int(np.argmin([loss_at(scene, f, surface=s)[0] for f in factors]))] for s in ("plane", "depth")}
    assert best["depth"] == 1.0
    assert best["plane"] >= 1.002


def test_no_textured_pixel_gives_zero_with_a_graph(scene):
    views, renders = scene
    _, depth, normal = renders[2]
    d = torch.from_numpy(depth)[..., None].requires_grad_(True)
    loss = multiview_ncc_loss(d, torch.from_numpy(normal), torch.zeros(H, W, 1), 2, views, 100)
    assert float(loss) == 0.0 and loss.requires_grad


def test_textured_pixels_leave_out_flat_transparent_and_border():
    grey = torch.zeros(20, 20)
    grey[:, 10:] = torch.rand(20, 10, generator=torch.Generator().manual_seed(0))
    alpha = torch.ones(20, 20)
    alpha[:, 15:] = 0
    ok = textured_pixels(grey, alpha)
    assert not ok[:, :7].any()  # flat over the whole patch
    assert not ok[:, 12:].any()  # the patch reaches a transparent pixel
    assert not ok[:3].any() and not ok[-3:].any()  # the patch leaves the image
    assert ok[5:15, 9:12].all()


def test_patch_ncc_is_invariant_to_gain_and_offset():
    a = torch.rand(4, 49, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(patch_ncc(a, 2 * a + 0.3), torch.ones(4), atol=1e-5)
    assert torch.allclose(patch_ncc(a, -a), -torch.ones(4), atol=1e-5)


def test_views_of_different_sizes_are_refused():
    with pytest.raises(ValueError, match="differ in size"):
        TrainingViews.from_arrays([np.zeros((4, 4, 3)), np.zeros((5, 4, 3))], [K, K], [np.eye(4), np.eye(4)])

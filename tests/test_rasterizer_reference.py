"""The PyTorch reference backend of rasterizer_cuda against closed forms, a dense per-pixel
re-implementation of the 2DGS loop, autograd's numerical check, invariances and bad input."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch

import rasterizer_cuda
from rasterizer_cuda import normal_from_depth

# these tests are about the reference itself: pin it (the default "auto" picks a compiled backend)
rasterize_surfels = functools.partial(rasterizer_cuda.rasterize_surfels, backend="torch")
rasterize_gaussians = functools.partial(rasterizer_cuda.rasterize_gaussians, backend="torch")
from rasterizer_cuda.reference.common import quat_to_rotmat
from rasterizer_cuda.reference.surfel_math import projected_center, surfel_transform


def camera(f: float = 40.0, w: int = 24, h: int = 20, dtype=torch.float64):
    K = torch.tensor([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]], dtype=dtype)
    return torch.eye(4, dtype=dtype), K, w, h


def quat_from_normal(n: torch.Tensor) -> torch.Tensor:
    """Quaternion (w,x,y,z) rotating +z onto the unit vectors n [N,3]."""
    z = torch.zeros_like(n)
    z[:, 2] = 1
    axis = torch.linalg.cross(z, n)
    s = axis.norm(dim=1, keepdim=True)
    angle = torch.atan2(s, n[:, 2:3])
    axis = torch.where(s > 1e-12, axis / s.clamp_min(1e-12), torch.tensor([1.0, 0, 0], dtype=n.dtype))
    return torch.cat([torch.cos(angle / 2), axis * torch.sin(angle / 2)], dim=1)


def random_scene(n: int, seed: int, dtype=torch.float64, depth=(1.5, 3.0), spread=0.5):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * 2 * spread
    means[:, 2] = depth[0] + torch.rand(n, generator=g, dtype=dtype) * (depth[1] - depth[0])
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = 0.05 + 0.15 * torch.rand(n, 2, generator=g, dtype=dtype)
    opac = 0.2 + 0.7 * torch.rand(n, generator=g, dtype=dtype)
    colors = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, colors


def dense_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, near, far):
    """Per-pixel 2DGS loop over all surfels in depth order, written the way the CUDA kernel reads
    (absolute pixel coordinates, k = x T_w - T_u, l = y T_w - T_v, p = k x l), O(N H W)."""
    R = quat_to_rotmat(quats)
    rc, tc = viewmat[:3, :3], viewmat[:3, 3]
    mean_c = means @ rc.T + tc
    M = torch.stack([(R[:, :, 0] @ rc.T) * scales[:, :1], (R[:, :, 1] @ rc.T) * scales[:, 1:], mean_c], -1)
    T = K @ M
    cam = -rc.T @ tc
    ys, xs = torch.meshgrid(torch.arange(h, dtype=means.dtype) + 0.5, torch.arange(w, dtype=means.dtype) + 0.5, indexing="ij")
    C = torch.zeros(h, w, colors.shape[1], dtype=means.dtype)
    Nrm = torch.zeros(h, w, 3, dtype=means.dtype)
    A = torch.zeros(h, w, dtype=means.dtype)
    D = torch.zeros(h, w, dtype=means.dtype)
    M1 = torch.zeros(h, w, dtype=means.dtype)
    M2 = torch.zeros(h, w, dtype=means.dtype)
    dist = torch.zeros(h, w, dtype=means.dtype)
    med = torch.zeros(h, w, dtype=means.dtype)
    Tr = torch.ones(h, w, dtype=means.dtype)
    done = torch.zeros(h, w, dtype=torch.bool)
    for i in torch.argsort(mean_c[:, 2]).tolist():
        zc = T[i, 2, 2]
        if not (near < zc < far):
            continue
        tu, tv, tw = T[i, 0], T[i, 1], T[i, 2]
        k = xs[..., None] * tw - tu
        l = ys[..., None] * tw - tv
        p = torch.linalg.cross(k, l, dim=-1)
        u, v = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
        rho3 = u * u + v * v
        c = torch.stack([tu[2] / tw[2], tv[2] / tw[2]])
        rho2 = 2 * ((xs - c[0]) ** 2 + (ys - c[1]) ** 2)
        use3 = rho3 <= rho2
        rho = torch.where(use3, rho3, rho2)
        z = torch.where(use3, u * tw[0] + v * tw[1] + tw[2], tw[2])
        alpha = torch.clamp(opac[i] * torch.exp(-0.5 * rho), max=0.99)
        ok = (alpha >= 1 / 255) & (z > near) & ~done
        test_t = Tr * (1 - alpha)
        stop = ok & (test_t < 1e-4)
        done = done | stop
        ok = ok & ~stop
        wgt = torch.where(ok, alpha * Tr, torch.zeros_like(Tr))
        n = R[i, :, 2] * torch.sign(-((means[i] - cam) * R[i, :, 2]).sum())
        m = far / (far - near) * (1 - near / torch.where(ok, z, torch.full_like(z, near)))
        dist = dist + wgt * (m * m * A + M2 - 2 * m * M1)
        med = torch.where(ok & (Tr > 0.5), z, med)
        C = C + wgt[..., None] * colors[i]
        Nrm = Nrm + wgt[..., None] * n
        A, D = A + wgt, D + wgt * z
        M1, M2 = M1 + wgt * m, M2 + wgt * m * m
        Tr = torch.where(ok, test_t, Tr)
    return {"rgb": C, "alpha": A[..., None], "normal": Nrm, "depth_expected": (D / torch.where(A > 0, A, torch.ones_like(A)))[..., None],
            "depth_median": med[..., None], "distortion": dist[..., None]}


OUTPUTS = ("rgb", "alpha", "normal", "depth_expected", "depth_median", "distortion")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tiled_equals_dense_2dgs_loop(seed):
    viewmat, K, w, h = camera(w=37, h=29)
    scene = random_scene(40, seed)
    near, far = 0.2, 100.0
    got = rasterize_surfels(*scene, viewmat, K, w, h, near=near, far=far)
    ref = dense_surfels(*scene, viewmat, K, w, h, near, far)
    assert got.alpha.max() > 0.5
    for key in OUTPUTS:
        torch.testing.assert_close(getattr(got, key), ref[key], atol=1e-9, rtol=1e-9, msg=key)


def test_float32_matches_float64():
    viewmat, K, w, h = camera(w=32, h=32)
    scene = random_scene(60, 3)
    r64 = rasterize_surfels(*scene, viewmat, K, w, h)
    r32 = rasterize_surfels(*[t.float() for t in scene], viewmat.float(), K.float(), w, h)
    for key in ("rgb", "alpha", "normal", "depth_median"):
        torch.testing.assert_close(getattr(r32, key).double(), getattr(r64, key), atol=2e-4, rtol=1e-4, msg=key)


def test_fronto_parallel_surfel_depth_normal_alpha():
    viewmat, K, w, h = camera(f=50.0, w=32, h=32)
    d, su, sv, o = 2.0, 0.3, 0.2, 0.8
    args = (torch.tensor([[0.0, 0.0, d]], dtype=torch.float64), torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
            torch.tensor([[su, sv]], dtype=torch.float64), torch.tensor([o], dtype=torch.float64),
            torch.tensor([[1.0, 0.5, 0.2]], dtype=torch.float64))
    r = rasterize_surfels(*args, viewmat, K, w, h)
    inside = r.alpha[..., 0] > 0
    assert inside.sum() > 50
    assert torch.allclose(r.depth_median[inside], torch.full_like(r.depth_median[inside], d), atol=1e-12)
    assert torch.allclose(r.depth_expected[inside], torch.full_like(r.depth_expected[inside], d), atol=1e-12)
    # normal = -camera axis (faces the camera), weighted by alpha
    n = r.normal[inside] / r.alpha[inside]
    assert torch.allclose(n, torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).expand_as(n), atol=1e-12)
    for row, col in [(16, 20), (10, 16), (19, 13)]:
        x, y = col + 0.5, row + 0.5
        u = (x - 16) * d / 50 / su
        v = (y - 16) * d / 50 / sv
        expected = o * math.exp(-(u * u + v * v) / 2)
        assert r.alpha[row, col, 0].item() == pytest.approx(expected, rel=1e-12)
        assert r.rgb[row, col].tolist() == pytest.approx([expected * c for c in (1.0, 0.5, 0.2)], rel=1e-12)
    assert float(r.distortion.abs().max()) < 1e-15


def test_tilted_surfel_renders_exact_ray_plane_depth():
    viewmat, K, w, h = camera(f=40.0, w=30, h=30)
    normal = torch.tensor([[0.4, -0.3, -0.8]], dtype=torch.float64)
    normal = normal / normal.norm()
    mean = torch.tensor([[0.1, -0.05, 2.5]], dtype=torch.float64)
    r = rasterize_surfels(mean, quat_from_normal(normal), torch.tensor([[0.4, 0.4]], dtype=torch.float64),
                          torch.tensor([0.9], dtype=torch.float64), torch.ones(1, 3, dtype=torch.float64), viewmat, K, w, h)
    n, p = normal[0], mean[0]
    checked = 0
    for row in range(0, h, 3):
        for col in range(0, w, 3):
            if r.alpha[row, col, 0] < 0.05:
                continue
            ray = torch.tensor([(col + 0.5 - 15) / 40, (row + 0.5 - 15) / 40, 1.0], dtype=torch.float64)
            t = (n @ p) / (n @ ray)
            assert r.depth_median[row, col, 0].item() == pytest.approx(float(t), rel=1e-10)
            checked += 1
    assert checked >= 10
    assert r.depth_median.max() - r.depth_median[r.alpha > 0.05].min() > 0.1  # depth varies: not centre depth


def test_two_surfels_median_and_distortion():
    viewmat, K, w, h = camera(f=40.0, w=24, h=20)
    means = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]], dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0]], dtype=torch.float64)
    scales = torch.tensor([[0.5, 0.5], [1.0, 1.0]], dtype=torch.float64)
    opac = torch.tensor([0.3, 0.9], dtype=torch.float64)
    near, far = 0.2, 100.0
    r = rasterize_surfels(means, quats, scales, opac, torch.ones(2, 3, dtype=torch.float64), viewmat, K, w, h, near=near, far=far)
    row, col = 10, 12  # pixel centre (12.5, 10.5): offset 0.5 px from the principal point
    a1 = 0.3 * math.exp(-((0.5 * 1.0 / 40 / 0.5) ** 2 * 2) / 2)
    a2 = 0.9 * math.exp(-((0.5 * 2.0 / 40 / 1.0) ** 2 * 2) / 2)
    w1, w2 = a1, a2 * (1 - a1)
    m = lambda z: far / (far - near) * (1 - near / z)
    assert r.depth_median[row, col, 0].item() == pytest.approx(2.0)  # T = 1 - a1 > 0.5 when the back one is composited
    assert r.distortion[row, col, 0].item() == pytest.approx(w1 * w2 * (m(1.0) - m(2.0)) ** 2, rel=1e-10)
    assert r.depth_expected[row, col, 0].item() == pytest.approx((w1 * 1 + w2 * 2) / (w1 + w2), rel=1e-12)
    single = rasterize_surfels(means[1:], quats[1:], scales[1:], opac[1:], torch.ones(1, 3, dtype=torch.float64), viewmat, K, w, h)
    assert float(single.distortion.abs().max()) < 1e-15


def test_normal_faces_camera_from_behind():
    viewmat, K, w, h = camera()
    mean = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64)
    flipped = torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64)  # 180 deg about x: normal +z -> -z
    for q in (torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64), flipped):
        r = rasterize_surfels(mean, q, torch.tensor([[0.3, 0.3]], dtype=torch.float64), torch.tensor([0.9], dtype=torch.float64),
                              torch.ones(1, 3, dtype=torch.float64), viewmat, K, w, h)
        n = r.normal[10, 12] / r.alpha[10, 12]
        assert n.tolist() == pytest.approx([0.0, 0.0, -1.0], abs=1e-12)


def test_gradcheck_all_outputs():
    viewmat, K, w, h = camera(f=30.0, w=10, h=9)
    means, quats, scales, opac, colors = random_scene(4, 7, spread=0.3)
    scales = scales + 0.1
    inputs = tuple(t.clone().requires_grad_() for t in (means, quats, scales, opac, colors))

    def fn(m, q, s, o, c):
        r = rasterize_surfels(m, q, s, o, c, viewmat, K, w, h, near=0.2)
        return tuple(getattr(r, k) for k in OUTPUTS)

    assert fn(*inputs)[1].max() > 0.3
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_gradcheck_sh_colors():
    viewmat, K, w, h = camera(f=30.0, w=8, h=8)
    means, quats, scales, opac, _ = random_scene(3, 11, spread=0.2)
    sh = (torch.randn(3, 16, 3, dtype=torch.float64) * 0.3).requires_grad_()
    means = means.clone().requires_grad_()
    fn = lambda m, c: rasterize_surfels(m, quats, scales + 0.1, opac, c, viewmat, K, w, h, sh_degree=3).rgb
    assert torch.autograd.gradcheck(fn, (means, sh), eps=1e-6, atol=1e-6, rtol=1e-4)


def _one_surfel(normal, sigma_px: float, lowpass: str, shift_px: float = 0.0, shift_y_px: float = 0.0):
    """One surfel (opacity 0.8) at depth 2 whose centre projects (shift_px, shift_y_px) off a pixel
    centre, both scales sigma_px pixels, oriented by `normal`."""
    viewmat, K, w, h = camera(f=50.0, w=33, h=33)
    s = sigma_px * 2.0 / 50.0
    n = torch.tensor([normal], dtype=torch.float64)
    mean = torch.tensor([[shift_px * 2.0 / 50.0, shift_y_px * 2.0 / 50.0, 2.0]], dtype=torch.float64)
    return rasterize_surfels(mean, quat_from_normal(n / n.norm()),
                             torch.full((1, 2), s, dtype=torch.float64), torch.tensor([0.8], dtype=torch.float64),
                             torch.ones(1, 3, dtype=torch.float64), viewmat, K, w, h, lowpass=lowpass)


def test_coverage_lowpass_leaves_large_face_on_surfels_unchanged():
    # the filter branch never wins for a face-on surfel wider than the filter: same image exactly
    for normal in ([0.0, 0.0, -1.0], [0.3, 0.0, -1.0]):
        a, b = _one_surfel(normal, 3.0, "2dgs"), _one_surfel(normal, 3.0, "coverage")
        assert torch.equal(a.alpha, b.alpha) and torch.equal(a.depth_median, b.depth_median)


def test_coverage_lowpass_edge_on_surfel_covers_nothing():
    # 2DGS's filter draws an edge-on surfel as a ~1 px blob of its full opacity; scaled by the
    # projected footprint (zero) it vanishes. The centre sits 1/4 px off a pixel column so that no
    # pixel ray lies in the surfel's plane (that ray's intersection is undefined).
    edge_on = [1.0, 0.0, -0.005]  # normal ⟂ the ray to the centre (0.01, 0, 2)
    blob = _one_surfel(edge_on, 3.0, "2dgs", shift_px=0.25).alpha[..., 0]
    assert blob[16, 16].item() == pytest.approx(0.8 * math.exp(-0.0625), rel=1e-9)
    assert blob[16, 18].item() == pytest.approx(0.8 * math.exp(-1.75**2), rel=1e-9)
    assert _one_surfel(edge_on, 3.0, "coverage", shift_px=0.25).alpha.max().item() == 0.0


@pytest.mark.parametrize("sigma_px, old_at_least", [(0.15, 20.0), (0.3, 5.0), (0.5, 1.9)])
def test_coverage_lowpass_keeps_the_footprint_of_sub_pixel_surfels(sigma_px, old_at_least):
    # sum of alpha over the pixels, averaged over sub-pixel positions of the centre, against the
    # integral o 2πσ² of the surfel: 2DGS's filter paints at least an o π blob (5-22x the footprint
    # of sub-pixel surfels); scaled by k = σ²/(σ² + 1/2) it stays within 1.8x (the max() with the
    # point-sampled ray-splat branch is what is left above 1)
    ideal = 0.8 * 2 * math.pi * sigma_px**2
    ratios = {"coverage": [], "2dgs": []}
    for lowpass, sx, sy in [(m, x, y) for m in ratios for x in (0, 0.25, 0.5, 0.75) for y in (0, 0.25, 0.5, 0.75)]:
        r = _one_surfel([0.0, 0.0, -1.0], sigma_px, lowpass, shift_px=sx, shift_y_px=sy)
        ratios[lowpass].append(r.alpha.sum().item() / ideal)
    assert 0.9 < sum(ratios["coverage"]) / 16 < 1.8
    assert sum(ratios["2dgs"]) / 16 > old_at_least


def test_gradcheck_coverage_lowpass():
    # sub-pixel tilted surfels: the scaled filter branch covers most pixels
    viewmat, K, w, h = camera(f=30.0, w=10, h=9)
    means, quats, scales, opac, colors = random_scene(4, 5, spread=0.2)
    scales = scales * 0.15
    inputs = tuple(t.clone().requires_grad_() for t in (means, quats, scales, opac, colors))

    def fn(m, q, s, o, c):
        r = rasterize_surfels(m, q, s, o, c, viewmat, K, w, h, near=0.2, lowpass="coverage")
        return tuple(getattr(r, k) for k in OUTPUTS)

    assert fn(*inputs)[1].max() > 0.05
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_screen_gradient_is_densification_gradient():
    """means2d.grad equals the gradient w.r.t. a screen-space translation of the surfel."""
    viewmat, K, w, h = camera(f=40.0, w=24, h=20)
    means, quats, scales, opac, colors = random_scene(1, 5, spread=0.1)
    scales = scales + 0.1
    r = rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h)
    loss = (r.rgb * torch.linspace(0, 1, w, dtype=torch.float64)[None, :, None]).sum()
    loss.backward()
    # translating the camera-space centre by delta*z/f moves its projection by delta px (x)
    delta = 1e-6
    shifted = means.clone()
    shifted[0, 0] += delta * means[0, 2] / 40.0
    r2 = rasterize_surfels(shifted, quats, scales, opac, colors, viewmat, K, w, h)
    loss2 = (r2.rgb * torch.linspace(0, 1, w, dtype=torch.float64)[None, :, None]).sum()
    assert r.means2d.grad[0, 0].item() == pytest.approx(((loss2 - loss) / delta).item(), rel=1e-4)
    assert r.radii[0] > 0


@pytest.mark.parametrize("lowpass", ["none", "coverage"])
def test_densification_gradient_counts_only_2dgs_ray_splat_pixels(lowpass):
    """means2d.grad is 2DGS's statistic whatever the filter: a surfel smaller than 2DGS's filter on both
    screen axes gets (almost) none, as under 2DGS's filter, where without this rule its unfiltered
    ray-splat gradient is the largest of all (densification ran away); a large surfel's is its
    screen-translation gradient (test above) under every filter."""
    g = torch.Generator().manual_seed(0)
    n = 3000
    means = (torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5) * 2
    means[:, 2] += 3
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    scales = torch.exp(torch.empty(n, 2, dtype=torch.float64).uniform_(math.log(5e-4), math.log(2e-2), generator=g))
    opac = 0.2 + 0.7 * torch.rand(n, generator=g, dtype=torch.float64)
    colors = torch.rand(n, 3, generator=g, dtype=torch.float64)
    K = torch.tensor([[180.0, 0, 100], [0, 180.0, 75], [0, 0, 1]], dtype=torch.float64)
    view = torch.eye(4, dtype=torch.float64)
    target = torch.rand(150, 200, 3, generator=g, dtype=torch.float64)
    T, _ = surfel_transform(means, quats, scales, view, K)
    xc, yc = projected_center(T)
    w = T[:, 2, 2]
    J = torch.stack([(T[:, 0, 0] - xc * T[:, 2, 0]) / w, (T[:, 0, 1] - xc * T[:, 2, 1]) / w,
                     (T[:, 1, 0] - yc * T[:, 2, 0]) / w, (T[:, 1, 1] - yc * T[:, 2, 1]) / w], -1).reshape(-1, 2, 2)
    largest = torch.linalg.eigvalsh(J @ J.transpose(1, 2))[:, 1].sqrt()
    grads = {}
    for mode in ("2dgs", lowpass):
        out = rasterize_surfels(means, quats, scales, opac, colors, view, K, 200, 150, near=0.2, far=100.0, lowpass=mode)
        (out.rgb - target).abs().sum().backward()
        grads[mode] = (out.means2d.grad.norm(dim=-1), out.radii > 0)
    small = grads["2dgs"][1] & grads[lowpass][1] & (largest < 0.6)
    large = grads["2dgs"][1] & grads[lowpass][1] & (largest > 0.8)
    assert small.sum() > 300 and large.sum() > 50
    for mode in ("2dgs", lowpass):
        grad = grads[mode][0]
        assert float(grad[small].mean()) < 0.02 * float(grad[large].mean()), mode


def rotation_about(axis, angle):
    axis = torch.tensor(axis, dtype=torch.float64)
    axis = axis / axis.norm()
    q = torch.cat([torch.tensor([math.cos(angle / 2)], dtype=torch.float64), axis * math.sin(angle / 2)])
    return q, quat_to_rotmat(q[None])[0]


def quat_mul(a, b):
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    return torch.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def test_rigid_motion_of_world_and_camera_changes_nothing():
    viewmat, K, w, h = camera(w=30, h=26)
    means, quats, scales, opac, colors = random_scene(30, 4)
    q, R = rotation_about([0.3, -1.0, 0.5], 0.7)
    t = torch.tensor([0.4, -2.0, 1.5], dtype=torch.float64)
    G = torch.eye(4, dtype=torch.float64)
    G[:3, :3], G[:3, 3] = R, t
    r1 = rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h)
    r2 = rasterize_surfels(means @ R.T + t, quat_mul(q.expand_as(quats), quats), scales, opac, colors,
                           viewmat @ torch.linalg.inv(G), K, w, h)
    for key in ("rgb", "alpha", "depth_expected", "depth_median", "distortion"):
        torch.testing.assert_close(getattr(r2, key), getattr(r1, key), atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(r2.normal, r1.normal @ R.T, atol=1e-9, rtol=1e-9)


def test_surfels_behind_camera_or_off_image_contribute_nothing():
    viewmat, K, w, h = camera(w=24, h=20)
    scene = random_scene(10, 8)
    base = rasterize_surfels(*scene, viewmat, K, w, h)
    extra_means = torch.tensor([[0.0, 0.0, -2.0], [0.2, 0.1, -0.5], [30.0, 0.0, 2.0], [0.0, -40.0, 3.0]], dtype=torch.float64)
    extra = (extra_means, torch.randn(4, 4, dtype=torch.float64), torch.full((4, 2), 0.3, dtype=torch.float64),
             torch.full((4,), 0.9, dtype=torch.float64), torch.rand(4, 3, dtype=torch.float64))
    merged = [torch.cat([a, b]) for a, b in zip(scene, extra)]
    r = rasterize_surfels(*merged, viewmat, K, w, h)
    for key in OUTPUTS:
        torch.testing.assert_close(getattr(r, key), getattr(base, key), atol=0, rtol=0)
    assert (r.radii[10:] == 0).all() and (r.radii[:10] > 0).any()


def test_gaussians_single_isotropic_matches_closed_form():
    viewmat, K, w, h = camera(f=50.0, w=32, h=32)
    d, s, o = 2.0, 0.1, 0.7
    r = rasterize_gaussians(torch.tensor([[0.0, 0.0, d]], dtype=torch.float64), torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
                            torch.tensor([[s, s, 1e-3]], dtype=torch.float64), torch.tensor([o], dtype=torch.float64),
                            torch.ones(1, 3, dtype=torch.float64), viewmat, K, w, h)
    var = (50 * s / d) ** 2 + 0.3  # projected variance in px² plus the 0.3 dilation (centre of the image: J = f/z)
    for row, col in [(16, 16), (16, 20), (12, 18)]:
        dx, dy = col + 0.5 - 16, row + 0.5 - 16
        assert r.alpha[row, col, 0].item() == pytest.approx(o * math.exp(-0.5 * (dx * dx + dy * dy) / var), rel=1e-9)
    inside = r.alpha[..., 0] > 0
    assert torch.allclose(r.depth_expected[inside], torch.full_like(r.depth_expected[inside], d))
    n = r.normal[16, 16] / r.alpha[16, 16]
    assert n.tolist() == pytest.approx([0, 0, -1.0], abs=1e-12)  # flattest axis (z) facing the camera


def test_gaussians_antialiased_scales_opacity_by_the_dilation():
    viewmat, K, w, h = camera(f=50.0, w=32, h=32)
    one = torch.ones(1, 3, dtype=torch.float64)

    def render(scales, antialiased, quat=(1.0, 0, 0, 0)):
        return rasterize_gaussians(torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64), torch.tensor([quat], dtype=torch.float64),
                                   torch.tensor([scales], dtype=torch.float64), torch.tensor([0.7], dtype=torch.float64),
                                   one, viewmat, K, w, h, antialiased=antialiased).alpha[..., 0]

    # isotropic, projected variance 1 px²: same shape, opacity times sqrt(1 / 1.3²)
    plain, aa = render([0.04, 0.04, 1e-3], False), render([0.04, 0.04, 1e-3], True)
    torch.testing.assert_close(aa, plain / 1.3, rtol=1e-9, atol=0)
    # a flat Gaussian seen edge-on (its thin axis across the view): 3DGS draws a line (σ 0.55 px) of
    # nearly full opacity, the compensated one keeps only the sliver its true width covers
    edge_on = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)  # thin z axis turned onto x
    line, sliver = render([0.1, 0.1, 1e-5], False, edge_on), render([0.1, 0.1, 1e-5], True, edge_on)
    assert line.max() > 0.4 and sliver.max() < 0.01  # the centre is 0.5 px from the nearest pixel centres


def test_gaussians_gradcheck_antialiased():
    viewmat, K, w, h = camera(f=30.0, w=9, h=8)
    means, quats, _, opac, colors = random_scene(3, 12, spread=0.3)
    scales = torch.tensor([[0.2, 0.15, 0.02], [0.1, 0.25, 0.01], [0.18, 0.2, 0.05]], dtype=torch.float64) * 0.2
    inputs = tuple(t.clone().requires_grad_() for t in (means, quats, scales, opac, colors))

    def fn(m, q, s, o, c):
        r = rasterize_gaussians(m, q, s, o, c, viewmat, K, w, h, antialiased=True)
        return r.rgb, r.alpha, r.normal, r.depth_expected

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_gaussians_covariance_input_equals_quats_scales():
    viewmat, K, w, h = camera(w=26, h=22)
    means, quats, _, opac, colors = random_scene(15, 9)
    scales = 0.05 + 0.1 * torch.rand(15, 3, dtype=torch.float64)
    R = quat_to_rotmat(quats)
    cov = R @ torch.diag_embed(scales**2) @ R.transpose(1, 2)
    a = rasterize_gaussians(means, quats, scales, opac, colors, viewmat, K, w, h)
    b = rasterize_gaussians(means, None, None, opac, colors, viewmat, K, w, h, covars=cov)
    torch.testing.assert_close(a.rgb, b.rgb)
    torch.testing.assert_close(a.normal, b.normal, atol=1e-9, rtol=1e-9)


def test_gaussians_gradcheck():
    viewmat, K, w, h = camera(f=30.0, w=9, h=8)
    means, quats, _, opac, colors = random_scene(3, 12, spread=0.3)
    scales = torch.tensor([[0.2, 0.15, 0.02], [0.1, 0.25, 0.01], [0.18, 0.2, 0.05]], dtype=torch.float64)
    inputs = tuple(t.clone().requires_grad_() for t in (means, quats, scales, opac, colors))

    def fn(m, q, s, o, c):
        r = rasterize_gaussians(m, q, s, o, c, viewmat, K, w, h)
        return r.rgb, r.alpha, r.normal, r.depth_expected

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_normal_from_depth_of_a_plane():
    viewmat, K, w, h = camera(f=40.0, w=20, h=16)
    n = torch.tensor([0.3, -0.2, -0.9], dtype=torch.float64)
    n = n / n.norm()
    p0 = torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64) + 0.5, torch.arange(w, dtype=torch.float64) + 0.5, indexing="ij")
    rays = torch.stack([(xs - 10) / 40, (ys - 8) / 40, torch.ones_like(xs)], -1)
    depth = ((n @ p0) / (rays @ n))[..., None]
    q, R = rotation_about([1.0, 2.0, 0.5], 0.4)
    view = torch.eye(4, dtype=torch.float64)
    view[:3, :3] = R.T  # camera rotated by R in the world
    got = normal_from_depth(depth, view, K)
    assert torch.allclose(got[1:-1, 1:-1], (R @ n).expand(h - 2, w - 2, 3), atol=1e-9)
    assert (got[0] == 0).all() and (got[:, -1] == 0).all()


def _good(dtype=torch.float32):
    viewmat, K, w, h = camera(dtype=dtype)
    return dict(means=torch.zeros(2, 3, dtype=dtype) + torch.tensor([0, 0, 2.0], dtype=dtype),
                quats=torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=dtype), scales=torch.full((2, 2), 0.1, dtype=dtype),
                opacities=torch.full((2,), 0.5, dtype=dtype), colors=torch.rand(2, 3, dtype=dtype),
                viewmat=viewmat, K=K, width=w, height=h)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(means=torch.zeros(2, 2)), "means: expected shape"),
        (dict(quats=torch.zeros(2, 3)), "quats: expected shape"),
        (dict(quats=torch.zeros(2, 4)), "quats: contains a zero"),
        (dict(scales=torch.zeros(2, 3)), "scales: expected shape"),
        (dict(scales=-torch.ones(2, 2)), "scales: expected positive"),
        (dict(opacities=torch.full((2,), 0.5, dtype=torch.float64)), "opacities: expected dtype"),
        (dict(opacities=torch.full((3,), 0.5)), "opacities: expected shape"),
        (dict(opacities=torch.full((2,), 1.5)), "opacities: expected values"),
        (dict(colors=torch.tensor([[0.1, float("nan"), 0.2], [0, 0, 0]])), "colors: contains NaN"),
        (dict(means=torch.tensor([[0, 0, float("inf")], [0, 0, 2.0]])), "means: contains NaN or Inf"),
        (dict(viewmat=torch.eye(3)), "viewmat: expected shape"),
        (dict(K=torch.zeros(3, 3)), "K: focal lengths"),
        (dict(width=0), "width: expected a positive int"),
        (dict(height=0), "height: expected a positive int"),
        (dict(means=torch.zeros(2, 3, dtype=torch.int64)), "means: expected dtype float32 or float64"),
    ],
)
def test_bad_input_raises_named_value_error(change, match):
    args = _good()
    args.update(change)
    with pytest.raises(ValueError, match=match):
        rasterize_surfels(**args, check_inputs=True)


def test_value_checks_are_opt_in(monkeypatch):
    # value checks read tensors back (a GPU sync each): off unless check_inputs=True or SUGAR2D_DEBUG=1;
    # shape, dtype and device checks always run
    args = {**_good(), "opacities": torch.full((2,), 1.5), "colors": torch.tensor([[0.1, float("nan"), 0.2], [0, 0, 0]])}
    monkeypatch.delenv("SUGAR2D_DEBUG", raising=False)
    out = rasterize_surfels(**args, backend="torch")
    assert out.rgb.shape == (args["height"], args["width"], 3)
    monkeypatch.setenv("SUGAR2D_DEBUG", "1")
    with pytest.raises(ValueError, match="opacities: expected values"):
        rasterize_surfels(**args, backend="torch")
    assert rasterize_surfels(**args, backend="torch", check_inputs=False).alpha.shape[-1] == 1
    monkeypatch.delenv("SUGAR2D_DEBUG")
    with pytest.raises(ValueError, match="opacities: expected shape"):
        rasterize_surfels(**{**args, "opacities": torch.full((3,), 0.5)}, backend="torch")


def test_bad_input_other_arguments():
    args = _good()
    with pytest.raises(ValueError, match="sh_degree: expected"):
        rasterize_surfels(**args, sh_degree=4)
    with pytest.raises(ValueError, match="colors: expected shape"):
        rasterize_surfels(**args, sh_degree=1)
    with pytest.raises(ValueError, match="background: expected shape"):
        rasterize_surfels(**args, background=torch.zeros(4))
    with pytest.raises(ValueError, match="near/far"):
        rasterize_surfels(**args, near=1.0, far=0.5)
    with pytest.raises(ValueError, match="lowpass: expected one of"):
        rasterize_surfels(**args, lowpass="mip")
    with pytest.raises(ValueError, match="backend: expected one of"):
        rasterize_surfels(**args, backend="opengl")
    with pytest.raises(ValueError, match="backend='cuda'"):
        rasterize_surfels(**args, backend="cuda")
    with pytest.raises(ValueError, match="viewmat: expected device|viewmat: expected dtype"):
        rasterize_surfels(**{**args, "viewmat": torch.eye(4, dtype=torch.float64)})
    g = _good()
    g["scales"] = torch.full((2, 3), 0.1)
    with pytest.raises(ValueError, match="covars: give either"):
        rasterize_gaussians(**g, covars=torch.eye(3).expand(2, 3, 3).contiguous())
    with pytest.raises(ValueError, match="depth: expected shape"):
        normal_from_depth(torch.zeros(4, 4), g["viewmat"], g["K"])
    with pytest.raises(ValueError, match="depth: zero-size"):
        normal_from_depth(torch.zeros(0, 4, 1), g["viewmat"], g["K"])


def _two_coplanar(z_first: float, z_second: float, tolerance: float, front: tuple = (), anchor: str = "nearest"):
    """Two fronto-parallel surfels overlapping at the image centre, red (opacity 0.6) at depth
    z_first and blue (opacity 0.5) at z_second, both 0.4 wide; `front` = (depth, opacity) adds a
    green one, as wide, in front of them."""
    viewmat, K, w, h = camera(f=40.0, w=24, h=20)
    depths, opacities, colours = [z_first, z_second], [0.6, 0.5], [[1.0, 0, 0], [0, 0, 1.0]]
    if front:
        depths, opacities, colours = depths + [front[0]], opacities + [front[1]], colours + [[0, 1.0, 0]]
    n = len(depths)
    means = torch.tensor([[0.0, 0.0, z] for z in depths], dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0]] * n, dtype=torch.float64)
    return rasterize_surfels(means, quats, torch.full((n, 2), 0.4, dtype=torch.float64),
                             torch.tensor(opacities, dtype=torch.float64), torch.tensor(colours, dtype=torch.float64),
                             viewmat, K, w, h, layer_tolerance=tolerance, layer_anchor=anchor)


def test_layered_compositing_averages_one_surface_independently_of_sort_order():
    row, col = 10, 12  # pixel centre 0.5 px off the principal point
    g = lambda z: math.exp(-((0.5 * z / 40 / 0.4) ** 2 * 2) / 2)
    for z_red, z_blue in ((2.0, 2.001), (2.001, 2.0)):
        r = _two_coplanar(z_red, z_blue, 0.01)
        a_red, a_blue = 0.6 * g(z_red), 0.5 * g(z_blue)
        opacity = 1 - (1 - a_red) * (1 - a_blue)
        expected = [opacity * a_red / (a_red + a_blue), 0.0, opacity * a_blue / (a_red + a_blue)]
        assert r.rgb[row, col].tolist() == pytest.approx(expected, rel=1e-9)
        assert r.alpha[row, col, 0].item() == pytest.approx(opacity, rel=1e-12)
        z_mean = (a_red * z_red + a_blue * z_blue) / (a_red + a_blue)
        assert r.depth_expected[row, col, 0].item() == pytest.approx(z_mean, rel=1e-12)
    # sort-order blending favours whichever is nearer: the colour flips with the order
    front_red, front_blue = _two_coplanar(2.0, 2.001, 0.0), _two_coplanar(2.001, 2.0, 0.0)
    assert front_red.rgb[row, col, 0] > front_red.rgb[row, col, 2]
    assert front_blue.rgb[row, col, 2] > front_blue.rgb[row, col, 0]


def test_layered_compositing_puts_a_farther_surface_behind_the_layer():
    layered, ordered = _two_coplanar(1.0, 2.0, 0.01), _two_coplanar(1.0, 2.0, 0.0)
    for name in ("rgb", "alpha", "depth_expected"):
        assert torch.allclose(getattr(layered, name), getattr(ordered, name), rtol=1e-12, atol=1e-14), name
    assert torch.equal(layered.depth_median, ordered.depth_median)


def _gauss(z: float) -> float:
    """The coplanar surfels' Gaussian at the test pixel, 0.5 px off their centre (0.4 wide, f = 40)."""
    return math.exp(-((0.5 * z / 40 / 0.4) ** 2 * 2) / 2)


def test_median_anchored_layer_is_not_set_by_a_transparent_splat_in_front():
    row, col = 10, 12
    a_red, a_blue, a_green = 0.6 * _gauss(2.0), 0.5 * _gauss(2.001), 0.05 * _gauss(1.8)
    # the nearest hit anchors the layer at the transparent green splat: the surface behind it, 10% deeper,
    # is blended in sort order (red over blue)
    nearest = _two_coplanar(2.0, 2.001, 0.01, front=(1.8, 0.05))
    ordered = a_green * np.array([0, 1, 0]) + (1 - a_green) * (a_red * np.array([1, 0, 0]) +
                                                               (1 - a_red) * a_blue * np.array([0, 0, 1]))
    assert nearest.rgb[row, col].tolist() == pytest.approx(ordered.tolist(), rel=1e-9)
    # anchored at the median (the red surfel), the surface is one layer, the green splat composited in front
    for z_red, z_blue in ((2.0, 2.001), (2.001, 2.0)):
        r = _two_coplanar(z_red, z_blue, 0.01, front=(1.8, 0.05), anchor="median")
        a_red, a_blue = 0.6 * _gauss(z_red), 0.5 * _gauss(z_blue)
        opacity = 1 - (1 - a_red) * (1 - a_blue)
        layer = opacity * (a_red * np.array([1, 0, 0]) + a_blue * np.array([0, 0, 1])) / (a_red + a_blue)
        assert r.rgb[row, col].tolist() == pytest.approx((a_green * np.array([0, 1, 0]) + (1 - a_green) * layer).tolist(),
                                                         rel=1e-9)
        assert r.alpha[row, col, 0].item() == pytest.approx(a_green + (1 - a_green) * opacity, rel=1e-12)
        z_mean = (a_red * z_red + a_blue * z_blue) / (a_red + a_blue)
        depth = (a_green * 1.8 + (1 - a_green) * opacity * z_mean) / (a_green + (1 - a_green) * opacity)
        assert r.depth_expected[row, col, 0].item() == pytest.approx(depth, rel=1e-12)
        assert torch.equal(r.depth_median, _two_coplanar(z_red, z_blue, 0.0, front=(1.8, 0.05)).depth_median)


def test_median_anchored_layer_keeps_an_occluder_in_front():
    # a half-transparent green surface far in front: the median is the surface behind it (T stays above
    # 0.5 after green), and green is composited in front of that layer, not averaged into it
    row, col = 10, 12
    r = _two_coplanar(2.0, 2.001, 0.01, front=(1.0, 0.4), anchor="median")
    a_red, a_blue, a_green = 0.6 * _gauss(2.0), 0.5 * _gauss(2.001), 0.4 * _gauss(1.0)
    opacity = 1 - (1 - a_red) * (1 - a_blue)
    layer = opacity * (a_red * np.array([1, 0, 0]) + a_blue * np.array([0, 0, 1])) / (a_red + a_blue)
    assert r.rgb[row, col].tolist() == pytest.approx((a_green * np.array([0, 1, 0]) + (1 - a_green) * layer).tolist(),
                                                     rel=1e-9)
    assert r.depth_median[row, col, 0].item() == pytest.approx(2.0, rel=1e-12)


def test_gradcheck_layered_compositing():
    viewmat, K, w, h = camera(f=30.0, w=10, h=9)
    means, quats, scales, opac, colors = random_scene(4, 7, spread=0.3)
    # fronto-parallel: a surfel's depth is its centre depth at every pixel, so no finite step moves a
    # splat across the layer boundary; two splats in one layer, one in front, one behind
    means[:, 2] = torch.tensor([2.0, 2.02, 1.2, 2.8], dtype=means.dtype)
    quats = torch.tensor([[1.0, 0, 0, 0]], dtype=means.dtype).repeat(4, 1)
    inputs = tuple(t.clone().requires_grad_() for t in (means, quats, scales + 0.1, opac, colors))

    for anchor in ("nearest", "median"):
        def fn(m, q, s, o, c):
            r = rasterize_surfels(m, q, s, o, c, viewmat, K, w, h, near=0.2, layer_tolerance=0.05, layer_anchor=anchor)
            return r.rgb, r.alpha, r.depth_expected

        assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)
    g = lambda m, o, c: rasterize_gaussians(m, quats, torch.cat([scales, scales[:, :1] * 0.1], 1), o, c, viewmat, K, w,
                                            h, layer_tolerance=0.05).rgb
    assert torch.autograd.gradcheck(g, (inputs[0], inputs[3], inputs[4]), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_layered_compositing_backend_choice():
    means, quats, scales, opac, colors = random_scene(5, 0)
    viewmat, K, w, h = camera()
    with pytest.raises(ValueError, match="layer_tolerance: expected >= 0"):
        rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, layer_tolerance=-0.1)
    with pytest.raises(ValueError, match="layer_anchor: expected one of"):
        rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, layer_tolerance=0.1, layer_anchor="mean")
    with pytest.raises(ValueError, match="backend='cuda'"):
        rasterizer_cuda.rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, backend="cuda",
                                          layer_tolerance=0.01)
    layered = rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, layer_tolerance=0.01)
    ordered = rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h)
    assert not torch.equal(layered.rgb, ordered.rgb)

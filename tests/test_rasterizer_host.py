"""The compiled rasterizer math (csrc/rasterize_math.h, host build) against the PyTorch reference:
every output and every gradient, surfels and 3D Gaussians, cameras inside and outside the cloud.
The CUDA kernels run the same header functions (their own parity tests are marked `gpu`)."""

from __future__ import annotations

import functools

import pytest
import torch

from rasterizer_cuda import rasterize_gaussians, rasterize_surfels
from rasterizer_cuda.build import load
from tests.test_rasterizer_reference import camera, random_scene

SURFEL_OUTPUTS = ("rgb", "alpha", "normal", "depth_expected", "depth_median", "distortion")
GAUSSIAN_OUTPUTS = ("rgb", "alpha", "normal", "depth_expected", "depth_median")


@pytest.fixture(scope="module", autouse=True)
def host_build():
    load("host")


def _cameras(dtype):
    """A camera in front of the cloud, one inside it (splats behind and around it), one looking
    at it from the side with a non-square image that does not divide into tiles."""
    views = []
    viewmat, K, w, h = camera(f=40.0, w=37, h=29, dtype=dtype)
    views.append((viewmat, K, w, h))
    inside = torch.eye(4, dtype=dtype)
    inside[2, 3] = -2.2  # camera at z = 2.2, amid the surfels (depth 1.5..3)
    views.append((inside, K, w, h))
    c, s = 0.6, 0.8
    side = torch.tensor([[c, 0, -s, 1.5], [0, 1, 0, 0.1], [s, 0, c, 0.3], [0, 0, 0, 1]], dtype=dtype)
    K2 = torch.tensor([[55.0, 0, 20.3], [0, 50.0, 17.1], [0, 0, 1]], dtype=dtype)
    views.append((side, K2, 41, 33))
    return views


def _render_surfels(scene, view, backend, sh=False, lowpass="2dgs", layer_tolerance=0.0, layer_anchor="nearest"):
    means, quats, scales, opac, colors = scene
    viewmat, K, w, h = view
    return rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, near=0.2, far=100.0,
                             sh_degree=(1 if sh else None), backend=backend, lowpass=lowpass,
                             layer_tolerance=layer_tolerance, layer_anchor=layer_anchor)


def _leaves(scene):
    return [t.detach().clone().requires_grad_(True) for t in scene]


def _loss(out, names, weights):
    return sum((getattr(out, k) * weights[k]).sum() for k in names)


def _compare(scene, view, render, names, dtype, out_tol, grad_tol):
    g = torch.Generator().manual_seed(7)
    ref_in, host_in = _leaves(scene), _leaves(scene)
    ref, host = render(ref_in, view, "torch"), render(host_in, view, "host")
    weights = {k: torch.randn(getattr(ref, k).shape, generator=g, dtype=dtype) for k in names}
    for k in names:
        a, b = getattr(ref, k), getattr(host, k)
        assert torch.isfinite(b).all(), k
        err = (a - b).norm() / a.norm().clamp_min(1e-30)
        assert err < out_tol, f"{k}: relative error {float(err):.2e}"
    assert torch.equal(ref.radii, host.radii)
    _loss(ref, names, weights).backward()
    _loss(host, names, weights).backward()
    for name, a, b in zip(("means", "quats", "scales", "opacities", "colors"), ref_in, host_in):
        err = (a.grad - b.grad).norm() / a.grad.norm().clamp_min(1e-30)
        assert err < grad_tol, f"d/d{name}: relative error {float(err):.2e}"


@pytest.mark.parametrize("lowpass", ["2dgs", "coverage", "none"])
@pytest.mark.parametrize("view_index", [0, 1, 2])
@pytest.mark.parametrize("seed", [0, 1])
def test_host_surfels_equal_reference_float64(seed, view_index, lowpass):
    scene = random_scene(300, seed)
    render = lambda *a: _render_surfels(*a, lowpass=lowpass)  # noqa: E731
    _compare(scene, _cameras(torch.float64)[view_index], render, SURFEL_OUTPUTS, torch.float64, 1e-10, 1e-8)


@pytest.mark.parametrize("lowpass", ["2dgs", "coverage", "none"])
def test_host_surfels_float32_within_kernel_tolerance(lowpass):
    scene = random_scene(2000, 3, dtype=torch.float32)
    render = lambda *a: _render_surfels(*a, lowpass=lowpass)  # noqa: E731
    _compare(scene, _cameras(torch.float32)[0], render, SURFEL_OUTPUTS, torch.float32, 1e-4, 1e-3)


@pytest.mark.parametrize("lowpass,layer_tolerance", [("2dgs", 0.0), ("none", 0.0), ("coverage", 0.05), ("none", 0.05)])
def test_host_surfels_sh_colours_and_densification_gradient(lowpass, layer_tolerance):
    means, quats, scales, opac, _ = random_scene(200, 4)
    sh = torch.randn(200, 4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 0.3
    view = _cameras(torch.float64)[0]
    grads = []
    for backend in ("torch", "host"):
        out = _render_surfels((means, quats, scales, opac, sh), view, backend, sh=True, lowpass=lowpass,
                              layer_tolerance=layer_tolerance)
        out.means2d.retain_grad()
        (out.rgb.square().sum() + out.depth_expected.sum()).backward()
        grads.append((out.rgb.detach(), out.means2d.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(grads[0][1], grads[1][1], rtol=1e-8, atol=1e-12)
    assert grads[1][1].abs().sum() > 0


def _render_gaussians(scene, view, backend, layer_tolerance=0.0):
    means, quats, scales, opac, colors = scene
    viewmat, K, w, h = view
    return rasterize_gaussians(means, quats, scales, opac, colors, viewmat, K, w, h, near=0.2, far=100.0, backend=backend,
                               layer_tolerance=layer_tolerance)


def _gaussian_scene(n, seed, dtype=torch.float64):
    means, quats, scales, opac, colors = random_scene(n, seed, dtype=dtype)
    third = 0.002 + 0.01 * torch.rand(n, 1, dtype=dtype, generator=torch.Generator().manual_seed(seed))
    return means, quats, torch.cat([scales, third], dim=1), opac, colors


@pytest.mark.parametrize("view_index", [0, 1, 2])
def test_host_gaussians_equal_reference_float64(view_index):
    scene = _gaussian_scene(300, 5)
    _compare(scene, _cameras(torch.float64)[view_index], _render_gaussians, GAUSSIAN_OUTPUTS, torch.float64, 1e-10, 1e-8)


# layered compositing (composite.composite_layered): a relative tolerance of 0.05 puts several of the
# cloud's splats (depth 1.5..3) into a pixel's front layer
@pytest.mark.parametrize("view_index", [0, 1, 2])
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("anchor", ["nearest", "median"])
def test_host_layered_surfels_equal_reference_float64(anchor, seed, view_index):
    render = lambda *a: _render_surfels(*a, layer_tolerance=0.05, layer_anchor=anchor)  # noqa: E731
    _compare(random_scene(300, seed), _cameras(torch.float64)[view_index], render, SURFEL_OUTPUTS, torch.float64,
             1e-10, 1e-8)


@pytest.mark.parametrize("anchor", ["nearest", "median"])
def test_host_layered_surfels_float32_within_kernel_tolerance(anchor):
    render = lambda *a: _render_surfels(*a, lowpass="coverage", layer_tolerance=0.02, layer_anchor=anchor)  # noqa: E731
    _compare(random_scene(2000, 3, dtype=torch.float32), _cameras(torch.float32)[0], render, SURFEL_OUTPUTS,
             torch.float32, 1e-4, 1e-3)


@pytest.mark.parametrize("view_index", [0, 1, 2])
def test_host_layered_gaussians_equal_reference_float64(view_index):
    render = lambda *a: _render_gaussians(*a, layer_tolerance=0.05)  # noqa: E731
    _compare(_gaussian_scene(300, 5), _cameras(torch.float64)[view_index], render, GAUSSIAN_OUTPUTS, torch.float64,
             1e-10, 1e-8)


def test_host_layered_differs_from_sort_order():
    # guards the comparisons above against a layered path that silently falls back to sort order, or a
    # median anchor that silently falls back to the nearest hit
    scene, view = random_scene(300, 0), _cameras(torch.float64)[0]
    layered, ordered = _render_surfels(scene, view, "host", layer_tolerance=0.05), _render_surfels(scene, view, "host")
    median = _render_surfels(scene, view, "host", layer_tolerance=0.05, layer_anchor="median")
    assert (layered.rgb - ordered.rgb).abs().max() > 1e-3
    assert (median.rgb - layered.rgb).abs().max() > 1e-3
    for out in (layered, median):
        assert torch.equal(out.depth_median, ordered.depth_median)
        assert torch.equal(out.distortion, ordered.distortion)


def test_host_writes_every_pixel_and_is_deterministic():
    from rasterizer_cuda.compiled import tile_rasterizer
    from rasterizer_cuda.reference import rasterize as reference

    means, quats, scales, opac, colors = random_scene(500, 6, dtype=torch.float32)
    viewmat, K, w, h = _cameras(torch.float32)[2]
    bg = torch.zeros(3)
    poisoned = reference.render_surfels(means, quats, scales, opac, colors, None, viewmat, K, w, h, bg, 0.2, 100.0,
                                        tile_rasterizer("host", poison=True))
    again = reference.render_surfels(means, quats, scales, opac, colors, None, viewmat, K, w, h, bg, 0.2, 100.0,
                                     tile_rasterizer("host"))
    for k in SURFEL_OUTPUTS:
        assert torch.isfinite(poisoned[k]).all(), k
        assert torch.equal(poisoned[k], again[k]), k
    layered = [reference.render_surfels(means, quats, scales, opac, colors, None, viewmat, K, w, h, bg, 0.2, 100.0,
                                        functools.partial(tile_rasterizer("host", poison=poison), layer_tolerance=0.02))
               for poison in (True, False)]
    for k in SURFEL_OUTPUTS:
        assert torch.isfinite(layered[0][k]).all(), k
        assert torch.equal(layered[0][k], layered[1][k]), k


def test_backend_choice_errors():
    means, quats, scales, opac, colors = random_scene(10, 0, dtype=torch.float32)
    viewmat, K, w, h = camera(dtype=torch.float32)
    with pytest.raises(ValueError, match="backend='cuda': expected float32 tensors on a CUDA device"):
        rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, backend="cuda")
    with pytest.raises(ValueError, match="at most 13 colour channels"):
        rasterize_surfels(means, quats, scales, opac, torch.rand(10, 14), viewmat, K, w, h, backend="host")
    with pytest.raises(ValueError, match="backend: expected one of"):
        rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, backend="gpu")


# The fused per-splat preprocessing (csrc/preprocess_math.h) that the compiled backends run instead
# of the reference's PyTorch preprocessing: every SH degree, both kinds, antialiased Gaussians.
@pytest.fixture
def preprocess_calls(monkeypatch):
    from rasterizer_cuda import compiled

    calls = []
    apply = compiled._Preprocess.apply

    def spy(module, config, *args):
        calls.append(config)
        return apply(module, config, *args)

    monkeypatch.setattr(compiled._Preprocess, "apply", spy)
    return calls


def _sh_scene(scene, sh_degree, seed):
    means, quats, scales, opac, colors = scene
    if sh_degree is None:
        return scene
    coeffs = torch.randn(means.shape[0], 16, 3, dtype=means.dtype, generator=torch.Generator().manual_seed(seed))
    return means, quats, scales, opac, 0.3 * coeffs


@pytest.mark.parametrize("view_index", [0, 1, 2])
@pytest.mark.parametrize("sh_degree", [None, 0, 1, 2, 3])
def test_host_fused_preprocessing_surfels_equal_reference_float64(preprocess_calls, sh_degree, view_index):
    def render(scene, view, backend):
        means, quats, scales, opac, colors = scene
        viewmat, K, w, h = view
        return rasterize_surfels(means, quats, scales, opac, colors, viewmat, K, w, h, near=0.2, far=100.0,
                                 sh_degree=sh_degree, backend=backend, lowpass="coverage")

    scene = _sh_scene(random_scene(300, view_index), sh_degree, 11)
    _compare(scene, _cameras(torch.float64)[view_index], render, SURFEL_OUTPUTS, torch.float64, 1e-10, 1e-8)
    assert [c[:2] for c in preprocess_calls] == [(0, -1 if sh_degree is None else sh_degree)]


@pytest.mark.parametrize("view_index", [0, 1, 2])
@pytest.mark.parametrize("sh_degree,antialiased", [(None, False), (0, True), (1, False), (2, True), (3, True)])
def test_host_fused_preprocessing_gaussians_equal_reference_float64(preprocess_calls, sh_degree, antialiased,
                                                                    view_index):
    def render(scene, view, backend):
        means, quats, scales, opac, colors = scene
        viewmat, K, w, h = view
        return rasterize_gaussians(means, quats, scales, opac, colors, viewmat, K, w, h, near=0.2, far=100.0,
                                   sh_degree=sh_degree, backend=backend, antialiased=antialiased)

    scene = _sh_scene(_gaussian_scene(300, view_index), sh_degree, 12)
    _compare(scene, _cameras(torch.float64)[view_index], render, GAUSSIAN_OUTPUTS, torch.float64, 1e-10, 1e-8)
    assert len(preprocess_calls) == 1 and preprocess_calls[0][0] == 1 and preprocess_calls[0][-1] == antialiased


def test_host_camera_gradient_and_covariances_use_the_reference_preprocessing(preprocess_calls):
    means, quats, scales, opac, colors = random_scene(200, 2)
    viewmat, K, w, h = _cameras(torch.float64)[2]
    grads = []
    for backend in ("torch", "host"):
        cam = viewmat.clone().requires_grad_(True)
        out = rasterize_surfels(means, quats, scales, opac, colors, cam, K, w, h, near=0.2, far=100.0, backend=backend)
        out.rgb.sum().backward()
        grads.append(cam.grad)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-8, atol=1e-12)
    g_means, g_quats, g_scales, g_opac, g_colors = _gaussian_scene(200, 2)
    from rasterizer_cuda.reference.gaussian_math import gaussian_covariance

    covars = gaussian_covariance(g_quats, g_scales)
    out = rasterize_gaussians(g_means, None, None, g_opac, g_colors, viewmat, K, w, h, covars=covars, backend="host")
    assert out.rgb.abs().sum() > 0
    assert preprocess_calls == []  # neither is fused


@pytest.mark.parametrize("layer_tolerance", [0.0, 0.02])
def test_host_tile_size_changes_nothing(monkeypatch, layer_tolerance):
    """The host loops over each splat's box within a tile, so a tile twice as wide (the kernels' 16)
    only adds pairs it skips: the same image bit for bit, the same gradients to rounding."""
    from rasterizer_cuda import compiled

    scene = random_scene(500, 8, dtype=torch.float64)
    view = _cameras(torch.float64)[2]
    renders = []
    for tile in (compiled.HOST_TILE, 2 * compiled.HOST_TILE):
        monkeypatch.setattr(compiled, "HOST_TILE", tile)
        leaves = _leaves(scene)
        out = _render_surfels(leaves, view, "host", layer_tolerance=layer_tolerance)
        _loss(out, SURFEL_OUTPUTS, {k: 1.0 + torch.arange(getattr(out, k).numel(), dtype=torch.float64).reshape(
            getattr(out, k).shape) % 3 for k in SURFEL_OUTPUTS}).backward()
        renders.append((out, [t.grad for t in leaves]))
    (a, ga), (b, gb) = renders
    for k in SURFEL_OUTPUTS:
        assert torch.equal(getattr(a, k), getattr(b, k)), k
    for x, y in zip(ga, gb):
        assert torch.allclose(x, y, rtol=1e-10, atol=1e-12)

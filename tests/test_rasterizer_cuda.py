"""CUDA kernels against the PyTorch reference (marked `gpu`; skipped without a CUDA device).

The reference is evaluated in float64 on the same float32 inputs, so the errors measure the
kernels' float32 arithmetic: every output within 1e-4 and every gradient within 1e-3 relative (L2).
Set R2D_PARITY_REPORT=file.json to record the worst errors (benchmarks/bench_rasterizer_gpu.py does).
"""

from __future__ import annotations

import json
import math
import os

import pytest
import torch

from rasterizer_cuda import rasterize_gaussians, rasterize_surfels

pytestmark = pytest.mark.gpu

SURFEL_OUTPUTS = ("rgb", "alpha", "normal", "depth_expected", "depth_median", "distortion")
GAUSSIAN_OUTPUTS = ("rgb", "alpha", "normal", "depth_expected", "depth_median")
INPUTS = ("means", "quats", "scales", "opacities", "colors")
_worst: dict = {}


def _record(key: str, err: float) -> None:
    _worst[key] = max(_worst.get(key, 0.0), err)
    path = os.environ.get("R2D_PARITY_REPORT")
    if path:
        with open(path, "w") as f:
            json.dump(_worst, f, indent=1, sort_keys=True)


def _scene(n: int, seed: int, width: int, third_scale: bool):
    """n splats in a 2x2x2 box at depth 2..4, sized to a few pixels at focal ~ width."""
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g) - 0.5) * 2.0
    means[:, 2] += 3.0
    quats = torch.randn(n, 4, generator=g)
    size = 0.6 / math.sqrt(n) * (0.5 + torch.rand(n, 3 if third_scale else 2, generator=g))
    if third_scale:
        size[:, 2] *= 0.05
    opac = 0.05 + 0.9 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    return [t.cuda() for t in (means, quats, size, opac, colors)]


def _view(kind: str, width: int, height: int):
    K = torch.tensor([[0.9 * width, 0, width / 2 + 0.3], [0, 0.9 * width, height / 2 - 0.2], [0, 0, 1]])
    viewmat = torch.eye(4)
    if kind == "inside":  # camera inside the cloud: splats behind, beside and crossing the near plane
        viewmat[2, 3] = -3.0
    return viewmat.cuda(), K.cuda()


CASES = [(500, 37, 29, "outside"), (500, 64, 48, "inside"), (20000, 256, 192, "outside"),
         (20000, 256, 192, "inside"), (100000, 800, 600, "outside")]


def _compare(render, names, n, width, height, where, seed, tag):
    gen = torch.Generator(device="cuda").manual_seed(seed)
    scene = _scene(n, seed, width, render in (_gaussians, _gaussians_layered))
    viewmat, K = _view(where, width, height)
    ref_in = [t.double().requires_grad_(True) for t in scene]
    cuda_in = [t.clone().requires_grad_(True) for t in scene]
    ref = render(ref_in, viewmat.double(), K.double(), width, height, "torch")
    out = render(cuda_in, viewmat, K, width, height, "cuda")
    weights = {k: torch.randn(getattr(out, k).shape, generator=gen, device="cuda") for k in names}
    for k in names:
        a, b = getattr(ref, k).detach(), getattr(out, k).detach().double()
        assert torch.isfinite(b).all(), k
        err = float((a - b).norm() / a.norm().clamp_min(1e-30))
        _record(f"{tag} output {k}", err)
        assert err < 1e-4, f"{k}: relative error {err:.2e}"
    assert torch.equal(ref.radii, out.radii)
    sum((getattr(ref, k) * weights[k].double()).sum() for k in names).backward()
    sum((getattr(out, k) * weights[k]).sum() for k in names).backward()
    for name, a, b in zip(INPUTS, ref_in, cuda_in):
        err = float((a.grad - b.grad.double()).norm() / a.grad.norm().clamp_min(1e-30))
        _record(f"{tag} grad {name}", err)
        assert err < 1e-3, f"d/d{name}: relative error {err:.2e}"


def _surfels(inputs, viewmat, K, width, height, backend):
    return rasterize_surfels(*inputs, viewmat, K, width, height, near=0.2, far=100.0, backend=backend)


def _surfels_coverage(inputs, viewmat, K, width, height, backend):
    return rasterize_surfels(*inputs, viewmat, K, width, height, near=0.2, far=100.0, backend=backend, lowpass="coverage")


def _gaussians(inputs, viewmat, K, width, height, backend):
    return rasterize_gaussians(*inputs, viewmat, K, width, height, near=0.2, far=100.0, backend=backend)


def _surfels_layered(inputs, viewmat, K, width, height, backend):
    return rasterize_surfels(*inputs, viewmat, K, width, height, near=0.2, far=100.0, backend=backend,
                             layer_tolerance=0.02)


def _gaussians_layered(inputs, viewmat, K, width, height, backend):
    return rasterize_gaussians(*inputs, viewmat, K, width, height, near=0.2, far=100.0, backend=backend,
                               layer_tolerance=0.02)


def _surfels_median_layered(inputs, viewmat, K, width, height, backend):
    return rasterize_surfels(*inputs, viewmat, K, width, height, near=0.2, far=100.0, backend=backend,
                             layer_tolerance=0.02, layer_anchor="median")


@pytest.mark.parametrize("n,width,height,where", CASES)
def test_cuda_surfels_match_reference(n, width, height, where):
    _compare(_surfels, SURFEL_OUTPUTS, n, width, height, where, seed=n % 97, tag="surfels")


@pytest.mark.parametrize("n,width,height,where", CASES[1:4])
def test_cuda_surfels_coverage_lowpass_match_reference(n, width, height, where):
    _compare(_surfels_coverage, SURFEL_OUTPUTS, n, width, height, where, seed=n % 97, tag="surfels coverage")


@pytest.mark.parametrize("n,width,height,where", CASES[:4])
def test_cuda_gaussians_match_reference(n, width, height, where):
    _compare(_gaussians, GAUSSIAN_OUTPUTS, n, width, height, where, seed=n % 89, tag="gaussians")


@pytest.mark.parametrize("n,width,height,where", CASES[:4])
def test_cuda_layered_surfels_match_reference(n, width, height, where):
    _compare(_surfels_layered, SURFEL_OUTPUTS, n, width, height, where, seed=n % 83, tag="surfels layered")


@pytest.mark.parametrize("n,width,height,where", CASES[:4])
def test_cuda_median_layered_surfels_match_reference(n, width, height, where):
    _compare(_surfels_median_layered, SURFEL_OUTPUTS, n, width, height, where, seed=n % 83,
             tag="surfels median-layered")


@pytest.mark.parametrize("n,width,height,where", CASES[:4])
def test_cuda_layered_gaussians_match_reference(n, width, height, where):
    _compare(_gaussians_layered, GAUSSIAN_OUTPUTS, n, width, height, where, seed=n % 79, tag="gaussians layered")


@pytest.mark.parametrize("lowpass", ["2dgs", "none"])
def test_cuda_densification_gradient_matches_reference(lowpass):
    scene = _scene(5000, 3, 256, False)
    viewmat, K = _view("outside", 256, 192)
    grads = []
    for backend, cast in (("torch", torch.float64), ("cuda", torch.float32)):
        out = rasterize_surfels(*[t.to(cast) for t in scene], viewmat.to(cast), K.to(cast), 256, 192, near=0.2,
                                far=100.0, backend=backend, lowpass=lowpass)
        (out.rgb.square().sum() + out.depth_expected.sum()).backward()
        grads.append(out.means2d.grad.double())
    err = float((grads[0] - grads[1]).norm() / grads[0].norm())
    _record(f"surfels {lowpass} grad means2d", err)
    assert err < 1e-3


def test_cuda_writes_every_pixel_and_repeats():
    from rasterizer_cuda.compiled import tile_rasterizer
    from rasterizer_cuda.reference import rasterize as reference

    means, quats, scales, opac, colors = _scene(20000, 5, 333, False)
    viewmat, K = _view("inside", 333, 211)
    bg = torch.zeros(3, device="cuda")
    runs = []
    for poison in (True, False, False):
        leaves = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors)]
        out = reference.render_surfels(*leaves, None, viewmat, K, 333, 211, bg, 0.2, 100.0,
                                       tile_rasterizer("cuda", poison=poison))
        for k in SURFEL_OUTPUTS:
            assert torch.isfinite(out[k]).all(), f"{k}: a pixel was not written"
        sum(out[k].sum() for k in SURFEL_OUTPUTS).backward()
        runs.append(({k: out[k].detach() for k in SURFEL_OUTPUTS}, [t.grad for t in leaves]))
    for k in SURFEL_OUTPUTS:  # the forward has no atomics: bit-identical
        assert torch.equal(runs[1][0][k], runs[2][0][k]) and torch.equal(runs[0][0][k], runs[1][0][k]), k
    for a, b in zip(runs[1][1], runs[2][1]):  # the backward's atomics change only the summation order
        assert float((a - b).norm() / a.norm().clamp_min(1e-30)) < 1e-5


def test_cuda_off_screen_and_empty_inputs():
    means, quats, scales, opac, colors = _scene(100, 1, 64, False)
    viewmat, K = _view("outside", 64, 48)
    behind = means.clone()
    behind[:, 2] = -behind[:, 2]  # all behind the camera
    out = _surfels([behind, quats, scales, opac, colors], viewmat, K, 64, 48, "cuda")
    assert out.alpha.abs().max() == 0 and (out.radii == 0).all()
    empty = [t[:0] for t in (means, quats, scales, opac, colors)]
    out = _surfels(empty, viewmat, K, 64, 48, "cuda")
    assert out.rgb.shape == (48, 64, 3) and out.alpha.abs().max() == 0


@pytest.mark.parametrize("kind,sh_degree", [("surfel", 3), ("surfel", 1), ("gaussian", 3), ("gaussian", 2)])
def test_cuda_fused_preprocessing_sh_colours_match_reference(kind, sh_degree):
    """The fused preprocessing kernels (SH colours, antialiased Gaussians) against the float64 reference."""
    means, quats, scales, opac, _ = _scene(20000, 9, 256, kind == "gaussian")
    sh = 0.3 * torch.randn(means.shape[0], 16, 3, generator=torch.Generator().manual_seed(9)).cuda()
    viewmat, K = _view("inside", 256, 192)

    def render(inputs, cast):
        fn = rasterize_surfels if kind == "surfel" else rasterize_gaussians
        extra = {} if kind == "surfel" else {"antialiased": True}
        return fn(*inputs, viewmat.to(cast), K.to(cast), 256, 192, sh_degree=sh_degree, near=0.2, far=100.0,
                  backend="cuda" if cast == torch.float32 else "torch", **extra)

    ref_in = [t.double().requires_grad_(True) for t in (means, quats, scales, opac, sh)]
    cuda_in = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, sh)]
    ref, out = render(ref_in, torch.float64), render(cuda_in, torch.float32)
    err = float((ref.rgb - out.rgb.double()).norm() / ref.rgb.norm())
    _record(f"{kind} sh{sh_degree} output rgb", err)
    assert err < 1e-4
    (ref.rgb.square().sum() + ref.normal.sum()).backward()
    (out.rgb.square().sum() + out.normal.sum()).backward()
    for name, a, b in zip(INPUTS, ref_in, cuda_in):
        err = float((a.grad - b.grad.double()).norm() / a.grad.norm().clamp_min(1e-30))
        _record(f"{kind} sh{sh_degree} grad {name}", err)
        assert err < 1e-3, f"d/d{name}: relative error {err:.2e}"

"""rasterizer_cuda on any card: the default architecture list, and what a kernel that cannot launch
does (explicit backend="cuda": one-line error naming the card and the fix; backend="auto": one
warning, then the host build). The launch failure is stubbed: there is no GPU here."""

from __future__ import annotations

import warnings

import pytest
import torch

import rasterizer_cuda.api as api
from rasterizer_cuda import build, compiled
from rasterizer_cuda.build import NO_GPU_ARCHS, arch_list

CUDA13 = [(7, 5), (8, 0), (8, 6), (8, 7), (8, 8), (8, 9), (9, 0), (10, 0), (10, 3), (11, 0), (12, 0), (12, 1)]
NO_IMAGE = "rasterizer_cuda: cudaGetLastError() failed: no kernel image is available for execution on the device"


def test_arch_list_without_a_gpu_covers_t4_to_h100_with_ptx():
    assert arch_list(NO_GPU_ARCHS, CUDA13) == "7.5;8.0;8.6;8.9;9.0+PTX"
    assert arch_list(NO_GPU_ARCHS, []) == "7.5;8.0;8.6;8.9;9.0+PTX"  # nvcc's list unknown: as asked


def test_arch_list_of_the_visible_gpus_clamped_to_nvcc():
    # every visible card, not only device 0; the newest gets PTX
    assert arch_list([(9, 0), (8, 6), (9, 0)], CUDA13) == "8.6;9.0+PTX"
    assert arch_list([(12, 0)], CUDA13) == "12.0+PTX"
    # a card newer than the toolkit: the newest architecture nvcc knows, whose PTX the driver JITs
    older = [(7, 5), (8, 0), (8, 6), (8, 9), (9, 0)]
    assert arch_list([(12, 0), (8, 6)], older) == "8.6;9.0+PTX"
    # a card older than the toolkit supports is left out; nothing left: the oldest supported is not
    # invented, the newest is built as PTX
    assert arch_list([(6, 1), (8, 0)], CUDA13) == "8.0+PTX"
    assert arch_list([(6, 1)], CUDA13) == "12.1+PTX"


def test_environment_arch_list_wins(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_CUDA_ARCH_LIST", "8.9")
    assert build._arch_list(tmp_path) == "8.9"
    monkeypatch.delenv("TORCH_CUDA_ARCH_LIST")
    monkeypatch.setattr(build, "visible_capabilities", lambda: [(8, 9), (8, 0)])
    monkeypatch.setattr(build, "nvcc_archs", lambda home: CUDA13)
    assert build._arch_list(tmp_path) == "8.0;8.9+PTX"


def test_nvcc_lists_its_architectures():
    home = build.find_cuda_home()
    if home is None or not (home / "bin" / "nvcc").exists():
        pytest.skip("no CUDA toolkit")
    archs = build.nvcc_archs(home)
    assert archs and archs == sorted(archs) and all(isinstance(m, int) for a in archs for m in a)


class _NoImageModule:
    """A CUDA extension whose kernels have no image for this card."""

    def rasterize_forward(self, *args):
        raise RuntimeError(NO_IMAGE)


def _fake_card(monkeypatch):
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda i=None: "NVIDIA RTX PRO 6000 Blackwell")
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda i=None: (12, 0))
    monkeypatch.setitem(build.built_archs, "cuda", "7.5;8.0;8.6;8.9;9.0")


def test_explicit_cuda_raises_one_line_naming_the_card(monkeypatch):
    _fake_card(monkeypatch)
    monkeypatch.setattr(compiled, "load", lambda kind: _NoImageModule())
    tiles = compiled.tile_rasterizer("cuda")
    z = torch.zeros(2, 2)
    with pytest.raises(compiled.KernelLaunchError) as err:
        tiles(z, torch.zeros(2), torch.zeros(2, 9), torch.zeros(2, 6), torch.zeros(2, 4), torch.ones(2, dtype=torch.bool),
              torch.ones(2), "surfel", 16, 16, 0.01, 100.0)
    text = str(err.value)
    assert "\n" not in text
    for part in ("RTX PRO 6000 Blackwell", "compute capability 12.0", "built for 7.5;8.0;8.6;8.9;9.0",
                 "no kernel image", 'TORCH_CUDA_ARCH_LIST="12.0+PTX"'):
        assert part in text


def test_an_argument_error_is_not_a_launch_failure():
    assert not compiled._is_launch_failure(RuntimeError("rasterizer_cuda: pair_params must be [N,9]"))
    assert compiled._is_launch_failure(RuntimeError(NO_IMAGE))
    assert compiled._is_launch_failure(RuntimeError("CUDA error: an illegal memory access was encountered"))


def _fallback_run(monkeypatch, fused):
    """Two backend="auto" renders on a (faked) card whose CUDA tile kernels cannot launch, with
    `fused` standing in for compiled.render_surfels; returns the host build's render, both outputs,
    the CUDA tile calls and the warnings."""
    _fake_card(monkeypatch)
    monkeypatch.setattr(api, "_cuda_failed", None)
    calls = []

    def failing_cuda(*args, **kwargs):
        calls.append("cuda tiles")
        raise compiled.KernelLaunchError("rasterizer_cuda: the CUDA kernels failed on X (compute capability 12.0; ...)")

    wrapped = api._cuda_with_fallback(failing_cuda)
    from tests.test_rasterizer_reference import _good

    g = _good()
    ref = api.rasterize_surfels(**g, backend="host")
    # _choose_backend's contract on a card: the CUDA tiles until a launch failed, then the host build
    monkeypatch.setattr(api, "_choose_backend", lambda backend, means, channels: (
        ("torch", api._host_fallback(means.device)) if api._cuda_failed else ("cuda", wrapped)))
    monkeypatch.setattr(compiled, "render_surfels", fused)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = api.rasterize_surfels(**g, backend="auto")
        again = api.rasterize_surfels(**g, backend="auto")
    return ref, out, again, calls, [str(w.message) for w in caught]


def _close(a, b):
    return torch.allclose(a, b, rtol=1e-6, atol=1e-9)


def test_auto_falls_back_to_the_host_build_once_when_the_preprocessing_cannot_launch(monkeypatch):
    fused_calls = []

    def fused_fails(choice, *args, **kwargs):
        fused_calls.append(choice)
        raise compiled.KernelLaunchError("rasterizer_cuda: the CUDA kernels failed on X (compute capability 12.0; ...)")

    ref, out, again, calls, messages = _fallback_run(monkeypatch, fused_fails)
    assert fused_calls == ["cuda"] and calls == []  # not tried again
    assert [m.count("continues with the host build") for m in messages] == [1]
    assert _close(out.rgb, ref.rgb) and _close(again.depth_median, ref.depth_median)
    assert api._cuda_failed is not None


def test_auto_falls_back_to_the_host_build_once_when_the_tiles_cannot_launch(monkeypatch):
    real = compiled.render_surfels
    ref, out, again, calls, messages = _fallback_run(
        monkeypatch, lambda choice, *args, **kwargs: real("host", *args, **kwargs))
    assert calls == ["cuda tiles"]  # the failing kernels are not tried again
    assert [m.count("continues with the host build") for m in messages] == [1]
    assert torch.equal(out.rgb, ref.rgb) and _close(again.depth_median, ref.depth_median)
    assert api._cuda_failed is not None


def test_kernel_labels_and_resource_rules():
    mangled = "_ZN50_GLOBAL__N__482f12a6_17_rasterize_cuda_cu_6f4059ec14forward_kernelILN3r2d4KindE0ELi8EEEvPKiS4_iPKf"
    assert build.kernel_label(mangled) == "forward_kernel<surfel,8>"
    assert build.kernel_label("_ZN50_GLOBAL__N__4_cu_6f4059ec21preprocess_vjp_kernelIfEEvN3r2d14PreprocessArgsIT_EEl") \
        == "preprocess_vjp_kernel<float>"
    assert build.kernel_label("_ZN3cub33CUB_300001_SM_900detail11EmptyKernelIvEEvv") == "cub:EmptyKernel"
    ok = {"arch": "sm_90", "registers": 48, "stack": 0, "local": 0, "shared": 10240}
    rows = [{**ok, "kernel": "forward_kernel<surfel,8>"}, {**ok, "kernel": "cub:DeviceRadixSortOnesweepKernel",
                                                            "shared": 49152, "stack": 16}]
    assert build.resource_problems(rows) == []  # cub's own kernels are not ours to judge
    spill = {**ok, "kernel": "backward_layered_kernel<surfel,16>", "stack": 224}
    wide = {**ok, "kernel": "forward_kernel<gaussian,16>", "shared": 34816}
    problems = build.resource_problems(rows + [spill, wide])
    assert len(problems) == 2 and "stack 224 B" in problems[0] and "> 16 KiB" in problems[1]


def test_built_kernels_keep_state_in_registers_and_forward_shared_memory_small():
    """The CUDA build (as CI compiles it) read back with cuobjdump: no kernel of ours has a stack
    frame (per-thread arrays in local memory), the sort-order forward kernels use <= 16 KiB of
    static shared memory, on every architecture built."""
    if build.find_cuda_home() is None:
        pytest.skip("no CUDA toolkit")
    tool = build.find_cuobjdump()
    if tool is None:
        pytest.skip("no cuobjdump (pip install nvidia-cuda-cuobjdump)")
    rows = build.resource_usage(build.built_library("cuda"), tool)
    names = {r["kernel"] for r in rows}
    for kind in ("surfel", "gaussian"):
        for cap in (8, 16):
            for kernel in ("forward_kernel", "backward_kernel", "forward_layered_kernel", "backward_layered_kernel"):
                assert f"{kernel}<{kind},{cap}>" in names
    assert {"preprocess_kernel<float>", "preprocess_vjp_kernel<float>"} <= names
    assert build.resource_problems(rows) == []

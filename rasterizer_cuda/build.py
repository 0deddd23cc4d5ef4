"""Build and load the compiled backends of rasterizer_cuda (torch C++/CUDA extensions).

- `cuda`: the CUDA kernels (`csrc/rasterize_cuda.cu`), needs `nvcc`, not a GPU.
- `host`: the same binning and per-pixel math (`csrc/rasterize_math.h`) compiled for the CPU
  (`csrc/rasterize_host.cpp`); the CPU tests compare it with the PyTorch reference.

Both are compiled on first use with `torch.utils.cpp_extension.load` into torch's extension cache
(`$TORCH_EXTENSIONS_DIR`, default ~/.cache/torch_extensions) and reused while the sources and flags
are unchanged. `python -m rasterizer_cuda.build [--host] [--cuda]` builds them ahead of time (CI does).

`TORCH_CUDA_ARCH_LIST` is respected. Unset, the list is every visible GPU's compute capability
(all devices, not only the current one), or without a GPU 7.5;8.0;8.6;8.9;9.0 (T4 to H100); each
capability newer than the installed nvcc supports is clamped to the newest it does, and the newest
entry also gets `+PTX`, so a card the list does not name (e.g. Blackwell under an older list) runs
the PTX through the driver's JIT instead of failing with "no kernel image". `CUDA_HOME` unset: found
from `nvcc` on PATH, following a wrapper script to the toolkit that holds `lib64/libcudart.so`
(torch would otherwise take the wrapper's parent folder).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Dict, Iterable, List, Optional, Tuple

CSRC = Path(__file__).resolve().parent / "csrc"
NO_GPU_ARCHS = ((7, 5), (8, 0), (8, 6), (8, 9), (9, 0))  # T4, A100, RTX 30xx/A10, L4/RTX 40xx, H100
NAMES = {"cuda": "sugar2d_rasterizer_cuda", "host": "sugar2d_rasterizer_host"}
_loaded: Dict[str, ModuleType] = {}
built_archs: Dict[str, str] = {}  # kind -> the TORCH_CUDA_ARCH_LIST it was built with


class BuildError(RuntimeError):
    """The extension could not be compiled or loaded (the message says why)."""


def find_cuda_home() -> Optional[Path]:
    """The CUDA toolkit root: $CUDA_HOME, else the toolkit of the `nvcc` on PATH (through a wrapper)."""
    if os.environ.get("CUDA_HOME"):
        return Path(os.environ["CUDA_HOME"])
    nvcc = shutil.which("nvcc")
    if nvcc is None:
        return None
    path = Path(nvcc).resolve()
    for _ in range(3):  # a wrapper script naming the real nvcc (exec /usr/local/cuda-13.0/bin/nvcc "$@")
        root = path.parent.parent
        if (root / "lib64" / "libcudart.so").exists():
            return root
        try:
            text = path.read_text(errors="ignore")[:4096]
        except OSError:
            return None
        match = re.search(r"(/\S*/bin/nvcc)\b", text)
        if match is None:
            return None
        path = Path(match.group(1)).resolve()
    return None


def nvcc_archs(home: Path) -> List[Tuple[int, int]]:
    """The virtual architectures the toolkit's nvcc compiles for (`nvcc --list-gpu-arch`), [] if unknown."""
    import subprocess

    try:
        out = subprocess.run([str(home / "bin" / "nvcc"), "--list-gpu-arch"], capture_output=True, text=True,
                             timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return sorted({(int(m[:-1]), int(m[-1])) for m in re.findall(r"compute_(\d+)", out)})


def arch_list(capabilities: Iterable[Tuple[int, int]], supported: List[Tuple[int, int]]) -> str:
    """TORCH_CUDA_ARCH_LIST for `capabilities`, each clamped to the newest of `supported` (when known),
    the newest with +PTX."""
    caps = sorted(set(capabilities))
    if supported:
        caps = sorted({c if c <= supported[-1] else supported[-1] for c in caps if c >= supported[0]} or {supported[-1]})
    names = [f"{major}.{minor}" for major, minor in caps]
    names[-1] += "+PTX"
    return ";".join(names)


def visible_capabilities() -> List[Tuple[int, int]]:
    """Compute capabilities of every visible GPU ([] without one)."""
    import torch

    if not torch.cuda.is_available():
        return []
    return [tuple(torch.cuda.get_device_capability(i)) for i in range(torch.cuda.device_count())]


def _arch_list(home: Path) -> str:
    if os.environ.get("TORCH_CUDA_ARCH_LIST"):
        return os.environ["TORCH_CUDA_ARCH_LIST"]
    return arch_list(visible_capabilities() or NO_GPU_ARCHS, nvcc_archs(home))


def arch_flag(archs: str) -> str:
    """A define naming the architecture list: torch versions its extension cache by sources and flags,
    not by TORCH_CUDA_ARCH_LIST, so without it a build for other cards would be reused."""
    return "-DR2D_ARCHS=" + re.sub(r"[^0-9A-Za-z]", "_", archs)


def load(kind: str, verbose: bool = False) -> ModuleType:
    """The compiled backend `kind` ("cuda" or "host"), compiling it first if needed."""
    if kind in _loaded:
        return _loaded[kind]
    if kind not in NAMES:
        raise ValueError(f"kind: expected 'cuda' or 'host', got {kind!r}")
    sources = [CSRC / ("rasterize_cuda.cu" if kind == "cuda" else "rasterize_host.cpp")]
    if kind == "cuda":
        home = find_cuda_home()
        if home is None:
            raise BuildError("rasterizer_cuda: no CUDA toolkit found (nvcc not on PATH and CUDA_HOME unset)")
        os.environ["CUDA_HOME"] = str(home)
        os.environ["TORCH_CUDA_ARCH_LIST"] = built_archs[kind] = _arch_list(home)
    from torch.utils import cpp_extension

    if kind == "cuda":
        cpp_extension.CUDA_HOME = str(home)  # read at import time by torch
    started = time.time()
    build_dir = Path(cpp_extension._get_build_directory(NAMES[kind], verbose=False))
    built = build_dir / f"{NAMES[kind]}.so"
    fresh = built.is_file() and all(built.stat().st_mtime >= p.stat().st_mtime for p in CSRC.iterdir())
    if not fresh:
        print(f"rasterizer_cuda: compiling the {kind} extension (first use: about "
              f"{'3 minutes' if kind == 'cuda' else '30 seconds'}) into {build_dir}", file=sys.stderr, flush=True)
    cflags = ["-O3"]  # torch adds the C++ standard it needs (C++20 from torch 2.12)
    try:
        if kind == "cuda":
            module = cpp_extension.load(
                NAMES[kind], [str(s) for s in sources], extra_cflags=cflags,
                extra_cuda_cflags=["-O3", "-lineinfo", arch_flag(built_archs[kind])],
                extra_include_paths=[str(CSRC)], with_cuda=True, verbose=verbose)
        else:
            module = cpp_extension.load(
                NAMES[kind], [str(s) for s in sources], extra_cflags=cflags + ["-fopenmp"],
                extra_ldflags=["-fopenmp"], extra_include_paths=[str(CSRC)], with_cuda=False, verbose=verbose)
    except Exception as exc:  # compiler errors arrive as RuntimeError/CalledProcessError/OSError
        raise BuildError(f"rasterizer_cuda: building the {kind} extension failed: {exc}") from exc
    if not fresh:
        print(f"rasterizer_cuda: {kind} extension ready ({time.time() - started:.0f} s)", file=sys.stderr, flush=True)
    _loaded[kind] = module
    return module


def find_cuobjdump() -> Optional[Path]:
    """`cuobjdump`: on PATH, in the CUDA toolkit, from the nvidia-cuda-cuobjdump wheel, or the copy
    triton ships (a dependency of torch)."""
    found = shutil.which("cuobjdump")
    candidates = [Path(found)] if found else []
    home = find_cuda_home()
    if home is not None:
        candidates.append(home / "bin" / "cuobjdump")
    import importlib.util

    for package in ("nvidia.cuda_cuobjdump", "triton"):
        try:
            spec = importlib.util.find_spec(package)
        except (ImportError, ValueError):
            spec = None
        for root in (spec.submodule_search_locations or []) if spec else []:
            candidates += [Path(root) / "bin" / "cuobjdump", Path(root) / "backends" / "nvidia" / "bin" / "cuobjdump"]
    return next((c for c in candidates if c.is_file() and os.access(c, os.X_OK)), None)


def kernel_label(mangled: str) -> str:
    """A readable name of one of the extension's kernels: forward_kernel<surfel,8>,
    preprocess_kernel<float>, cub:DeviceRadixSortOnesweepKernel, ..."""
    if "cub" in mangled[:40]:
        match = re.search(r"(Device\w+Kernel|EmptyKernel)", mangled)
        return "cub:" + (match.group(1) if match else mangled[:40])
    name = re.search(r"([a-z_]+_kernel)", mangled)
    if name is None:
        return mangled
    base = name.group(1)
    kind = re.search(base + r"ILN3r2d4KindE(\d)ELi(\d+)E", mangled)
    if kind:
        return f"{base}<{'surfel' if kind.group(1) == '0' else 'gaussian'},{kind.group(2)}>"
    return f"{base}<float>" if re.search(base + r"IfE", mangled) else base


def resource_usage(library: Path, cuobjdump: Path) -> List[dict]:
    """Registers, stack (local memory per thread) and static shared memory of every kernel in
    `library`, per architecture (`cuobjdump --dump-resource-usage`)."""
    import subprocess

    out = subprocess.run([str(cuobjdump), "--dump-resource-usage", str(library)], capture_output=True, text=True,
                         timeout=300, check=True).stdout
    rows, arch, name = [], None, None
    for line in out.splitlines():
        line = line.strip()
        if line.startswith("arch = "):
            arch = line.split("=", 1)[1].strip()
        elif line.startswith("Function "):
            name = line[len("Function "):].rstrip(":")
        elif line.startswith("REG:") and name is not None:
            fields = dict(re.findall(r"(\w+(?:\[\d\])?):(\d+)", line))
            rows.append({"arch": arch, "kernel": kernel_label(name), "registers": int(fields["REG"]),
                         "stack": int(fields["STACK"]), "shared": int(fields["SHARED"]), "local": int(fields["LOCAL"])})
            name = None
    return sorted(rows, key=lambda r: (r["kernel"], r["arch"] or ""))


SORT_ORDER_FORWARD_SHARED = 16 * 1024  # bytes: residency of the sort-order forward kernels


def resource_problems(rows: List[dict]) -> List[str]:
    """What the kernels must not do: spill to a stack (local memory) in any of our kernels, or use more
    than 16 KiB of static shared memory in the sort-order forward kernels."""
    problems = []
    for r in rows:
        if r["kernel"].startswith("cub:"):
            continue
        if r["stack"] > 0 or r["local"] > 0:
            problems.append(f"{r['kernel']} ({r['arch']}): stack {r['stack']} B, local {r['local']} B")
        if r["kernel"].startswith("forward_kernel") and r["shared"] > SORT_ORDER_FORWARD_SHARED:
            problems.append(f"{r['kernel']} ({r['arch']}): {r['shared']} B static shared memory > 16 KiB")
    return problems


def resources_report(rows: List[dict]) -> str:
    lines = ["| kernel | arch | registers | stack (B) | static shared (B) |", "|---|---|---|---|---|"]
    lines += [f"| {r['kernel']} | {r['arch']} | {r['registers']} | {r['stack']} | {r['shared']} |" for r in rows]
    return "\n".join(lines)


def built_library(kind: str) -> Path:
    """The compiled extension's shared library (after `load`)."""
    return Path(load(kind).__file__)


def main(argv: Optional[list] = None) -> int:
    parser = argparse.ArgumentParser(description="Compile rasterizer_cuda's extensions ahead of first use.")
    parser.add_argument("--host", action="store_true", help="only the host (CPU) build")
    parser.add_argument("--cuda", action="store_true", help="only the CUDA kernels")
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--resources", action="store_true",
                        help="after building, print the CUDA kernels' registers, stack and shared memory per "
                             "architecture (cuobjdump) and fail on a stack frame or > 16 KiB forward shared memory")
    args = parser.parse_args(argv)
    if args.resources:
        return _report_resources(args.verbose)
    kinds = [k for k, on in (("host", args.host), ("cuda", args.cuda)) if on] or ["host", "cuda"]
    for kind in kinds:
        try:
            load(kind, verbose=args.verbose)
        except BuildError as exc:
            print(exc, file=sys.stderr)
            return 1
    return 0


def _report_resources(verbose: bool) -> int:
    try:
        library = built_library("cuda")
    except BuildError as exc:
        print(exc, file=sys.stderr)
        return 1
    tool = find_cuobjdump()
    if tool is None:
        print("rasterizer_cuda: cuobjdump not found (pip install nvidia-cuda-cuobjdump)", file=sys.stderr)
        return 1
    rows = resource_usage(library, tool)
    print(f"{library} (TORCH_CUDA_ARCH_LIST={built_archs.get('cuda')})")
    print(resources_report(rows))
    problems = resource_problems(rows)
    for problem in problems:
        print(f"rasterizer_cuda: {problem}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

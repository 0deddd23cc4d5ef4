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
                extra_cuda_cflags=["-O3", "-lineinfo"],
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


def main(argv: Optional[list] = None) -> int:
    parser = argparse.ArgumentParser(description="Compile rasterizer_cuda's extensions ahead of first use.")
    parser.add_argument("--host", action="store_true", help="only the host (CPU) build")
    parser.add_argument("--cuda", action="store_true", help="only the CUDA kernels")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args(argv)
    kinds = [k for k, on in (("host", args.host), ("cuda", args.cuda)) if on] or ["host", "cuda"]
    for kind in kinds:
        try:
            load(kind, verbose=args.verbose)
        except BuildError as exc:
            print(exc, file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

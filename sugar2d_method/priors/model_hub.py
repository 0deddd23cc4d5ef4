"""Metric3D ONNX files by name: a cache folder, a pinned download, and an offline message.

`resolve_model(spec)` turns what the user gave (`--model`, `--pipeline.datamanager.prior-model`,
`$SUGAR2D_METRIC3D_ONNX`, else `DEFAULT_MODEL`) into a local file: an existing path is used as it
is; a known name (`KNOWN_MODELS`) is looked up in the cache (`$SUGAR2D_CACHE`, else
`$XDG_CACHE_HOME/sugar2d`, else `~/.cache/sugar2d`) and, on a miss, downloaded from a pinned
revision of the onnx-community repository (`$HF_ENDPOINT` replaces the host, as for
huggingface_hub) with a progress bar, into a temporary file beside the target that is size- and
sha256-checked and then renamed into place; any failure removes it, so the cache never holds a
partial file. Offline (`SUGAR2D_OFFLINE=1` or `HF_HUB_OFFLINE=1`, or no connection) a miss stops
with one line naming what is missing, where it was looked for, and the command that fetches it on
another machine.
"""

from __future__ import annotations

import hashlib
import http.client
import os
import shlex
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Optional

DEFAULT_MODEL = "metric3d-vit-small"
DEFAULT_ENDPOINT = "https://huggingface.co"
CHUNK = 1 << 20


@dataclass(frozen=True)
class HubFile:
    repo: str  # Hugging Face repository
    revision: str  # pinned commit (files there have been re-uploaded before)
    filename: str  # path inside the repository
    size: int  # bytes, from the repository's LFS record
    sha256: str  # from the repository's LFS record


KNOWN_MODELS: Dict[str, HubFile] = {
    "metric3d-vit-small": HubFile("onnx-community/metric3d-vit-small", "ee63b95d92d2f629b3e019e88f57eea7c1e97d4b",
                                  "onnx/model_fp16.onnx", 75_778_144,
                                  "4afcc0893dbb3c0c63e270f8bb24bfa63ccf2dc68ab9c0c3601fdae4f0aafd9b"),
    "metric3d-vit-large": HubFile("onnx-community/metric3d-vit-large", "7d679e55ebc155d3f7c919371f0784080fb5f5bd",
                                  "onnx/model_fp16.onnx", 825_204_259,
                                  "bede661725a7e1808f2cd69d07f3d2a6e5b011a1bde4128e5df9d21232224d8e"),
}


def cache_dir() -> Path:
    if os.environ.get("SUGAR2D_CACHE"):
        return Path(os.environ["SUGAR2D_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "sugar2d"


def cached_path(name: str) -> Path:
    entry = KNOWN_MODELS[name]
    return cache_dir() / "models" / name / Path(entry.filename).name


def is_offline() -> bool:
    return any(os.environ.get(v, "").strip().lower() in ("1", "true", "yes", "on") for v in ("SUGAR2D_OFFLINE", "HF_HUB_OFFLINE"))


def file_url(entry: HubFile) -> str:
    endpoint = os.environ.get("HF_ENDPOINT", DEFAULT_ENDPOINT).rstrip("/")
    return f"{endpoint}/{entry.repo}/resolve/{entry.revision}/{entry.filename}"


def offline_message(name: str, why: str) -> str:
    target = cached_path(name)
    url = file_url(KNOWN_MODELS[name])
    return (f"model {name}: not in the cache (looked for {target}) and {why}; on a connected machine run "
            f"`curl -L -o {target.name} {shlex.quote(url)}` and copy the file to {target} "
            f"(or pass the file's path instead of the name)")


def model_spec(spec: Optional[str]) -> str:
    """What to load: `spec`, else $SUGAR2D_METRIC3D_ONNX, else DEFAULT_MODEL."""
    return str(spec) if spec else os.environ.get("SUGAR2D_METRIC3D_ONNX") or DEFAULT_MODEL


def resolve_model(spec: Optional[str], progress: Optional[Callable[[str, int], Callable[[int], None]]] = None) -> Path:
    """The local ONNX file for `spec` (a path or a known name; None: see `model_spec`),
    downloading a known model on a cache miss."""
    spec = model_spec(spec)
    path = Path(spec).expanduser()
    if path.is_file():
        return path
    if spec not in KNOWN_MODELS:
        raise ValueError(f"model {spec!r}: no such file, and not a known model name (known: {', '.join(KNOWN_MODELS)})")
    target = cached_path(spec)
    entry = KNOWN_MODELS[spec]
    if target.is_file():
        if target.stat().st_size != entry.size:
            raise ValueError(f"{target}: {target.stat().st_size} bytes, but {spec} has {entry.size}; delete it to download again")
        return target
    if is_offline():
        raise ValueError(offline_message(spec, "downloads are off (SUGAR2D_OFFLINE / HF_HUB_OFFLINE)"))
    download(entry, target, progress or rich_progress)
    return target


def rich_progress(description: str, total: int) -> Callable[[int], None]:
    """A rich progress bar on stderr; returns the callback that advances it (0 bytes = finished)."""
    from rich.console import Console
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TransferSpeedColumn

    bar = Progress(TextColumn(description), BarColumn(), DownloadColumn(), TransferSpeedColumn(),
                   console=Console(stderr=True), transient=True)
    task = bar.add_task(description, total=total)
    bar.start()

    def advance(n: int) -> None:
        if n:
            bar.update(task, advance=n)
        else:
            bar.stop()

    return advance


def download(entry: HubFile, target: Path, progress: Callable[[str, int], Callable[[int], None]]) -> None:
    """Fetch `entry` into `target` atomically (see the module docstring)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.part")
    url = file_url(entry)
    name = target.parent.name
    digest, got = hashlib.sha256(), 0
    try:
        try:
            with urllib.request.urlopen(urllib.request.Request(url, headers={"User-Agent": "sugar2d"}), timeout=60) as resp, \
                    open(tmp, "wb") as out:
                advance = progress(f"downloading {name}", entry.size)
                try:
                    while chunk := resp.read(CHUNK):
                        out.write(chunk)
                        digest.update(chunk)
                        got += len(chunk)
                        advance(len(chunk))
                finally:
                    advance(0)
        except (urllib.error.URLError, http.client.HTTPException, OSError) as exc:  # a dropped connection: either of the last two
            reason = getattr(exc, "reason", None) or exc
            if got == 0 and not isinstance(exc, urllib.error.HTTPError):
                raise ValueError(offline_message(name, f"the download failed ({reason})")) from None
            raise ValueError(f"model {name}: download from {url} failed after {got} bytes ({reason}); nothing was kept, "
                             "run again to retry") from None
        if got != entry.size:
            raise ValueError(f"model {name}: download from {url} ended after {got} of {entry.size} bytes; nothing was kept, "
                             "run again to retry")
        if digest.hexdigest() != entry.sha256:
            raise ValueError(f"model {name}: the file from {url} has sha256 {digest.hexdigest()}, expected {entry.sha256}; "
                             "nothing was kept")
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)

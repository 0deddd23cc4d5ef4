"""Benchmark suites as data: `configs/bench/*.yaml` read by `sugar2d-bench --suite FILE`.

A suite names its scenes (folders, relative to `root`, which `--root` replaces) and any of
`sugar2d-bench`'s settings by their flag names with underscores (`methods`, `max_num_iterations`,
`dataparser_args`, ...). A scene is a folder name, or a mapping `{name: bunny, synth: {...}}` whose
`synth` block (any `sugar2d-synth` option, underscores) renders the scene into ROOT/NAME first when
it is not there yet, so a synthetic suite reproduces from the file alone. Flags given on the
command line override the file.
"""

from __future__ import annotations

import dataclasses
import difflib
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from sugar2d_method.presets import apply_overrides, read_yaml

SUITE_ONLY = {"description", "root", "scenes"}


@dataclasses.dataclass
class Suite:
    path: Path
    root: Path
    scenes: List[Tuple[str, Optional[Dict[str, Any]]]]  # (folder name, sugar2d-synth options or None)
    settings: Dict[str, Any]  # the other keys: BenchArgs fields


def read_suite(path: Path, fields: List[str]) -> Suite:
    """The suite file at `path`; `fields` are the bench settings it may set."""
    data = read_yaml(path)
    for key in data:
        if key not in SUITE_ONLY and key not in fields:
            near = difflib.get_close_matches(key, sorted(SUITE_ONLY | set(fields)), n=1)
            raise ValueError(f"{path}: unknown key {key!r}" + (f" (nearest: {near[0]})" if near else ""))
    scenes = []
    for entry in data.get("scenes") or []:
        if isinstance(entry, str):
            scenes.append((entry, None))
        elif isinstance(entry, dict) and isinstance(entry.get("name"), str) and set(entry) <= {"name", "synth"}:
            scenes.append((entry["name"], dict(entry.get("synth") or {})))
        else:
            raise ValueError(f"{path}: a scene is a folder name or {{name: NAME, synth: {{...}}}}, got {entry!r}")
    if not scenes:
        raise ValueError(f"{path}: 'scenes' lists no scene")
    root = Path(data.get("root") or ".")
    return Suite(Path(path), root, scenes, {k: v for k, v in data.items() if k not in SUITE_ONLY})


def prepare_scenes(suite: Suite, root: Path) -> List[Path]:
    """The suite's scene folders under `root`, rendering the synthetic ones that are missing."""
    from sugar2d_method.synth.scene import SynthConfig, write_scene

    out = []
    for name, synth in suite.scenes:
        folder = root / name
        if synth is not None and not (folder / "transforms.json").is_file():
            cfg = SynthConfig()
            apply_overrides(cfg, synth, f"{suite.path}: scene {name}")
            print(f"rendering {folder} ({', '.join(f'{k}={v}' for k, v in synth.items()) or 'defaults'})")
            write_scene(folder, cfg)
        out.append(folder)
    return out

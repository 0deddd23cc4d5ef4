"""Method presets as data: `configs/methods/*.yaml` → nerfstudio `TrainerConfig`s.

A file names one registered method:
    name: sugar2d-2dgs                  # the ns-train method name (and the run folder's)
    description: "..."                  # what `ns-train -h` shows
    base: sugar2d                       # a base built in code: sugar2d (stages 1+2) or sugar2d-refine
    tables: {2: 1}                      # optional: paper table -> row (2: ablation, 3: refinement)
    overrides:                          # dotted field paths of the TrainerConfig, as in ns-train flags
      stop_after_stage1: true           #   (with underscores): --pipeline.model.dbscan False is
      pipeline.model.dbscan: false      #   pipeline.model.dbscan: false
The base configs hold the paper's defaults (the config dataclasses' defaults, stated once); a file
says only how its method differs. Every key is checked against the config dataclasses and every value
against the field's type: a typo stops with one line naming the file, the key and the nearest field.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import types
import typing
from pathlib import Path
from typing import Any, Callable, Dict, List, Literal, Optional, Tuple, Union, get_args, get_origin

import yaml

CONFIG_ROOT = Path(__file__).resolve().parents[1] / "configs"
TOP_KEYS = {"name", "description", "base", "tables", "overrides"}


@dataclasses.dataclass
class Preset:
    name: str
    description: str
    base: str
    overrides: Dict[str, Any]
    tables: Dict[int, int] = dataclasses.field(default_factory=dict)  # paper table -> row
    path: Optional[Path] = None


def read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: not readable YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at the top level")
    return data


def read_preset(path: Path) -> Preset:
    data = read_yaml(path)
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        near = difflib.get_close_matches(unknown[0], sorted(TOP_KEYS), n=1)
        raise ValueError(f"{path}: unknown key {unknown[0]!r}" + (f" (nearest: {near[0]})" if near else "")
                         + f"; a preset has {', '.join(sorted(TOP_KEYS))}")
    for key in ("name", "description", "base"):
        if not isinstance(data.get(key), str) or not data[key]:
            raise ValueError(f"{path}: {key!r} must be a non-empty string")
    overrides = data.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise ValueError(f"{path}: 'overrides' must map dotted field paths to values")
    tables = data.get("tables") or {}
    if not (isinstance(tables, dict) and all(isinstance(k, int) and isinstance(v, int) for k, v in tables.items())):
        raise ValueError(f"{path}: 'tables' must map paper table numbers to row numbers, e.g. {{2: 1}}")
    return Preset(data["name"], data["description"], data["base"], overrides, tables, Path(path))


def _field_type(obj: Any, name: str):
    try:
        return typing.get_type_hints(type(obj)).get(name, Any)
    except (NameError, TypeError):  # an annotation that does not resolve: the value is not checked
        return Any


def _matches(value: Any, tp) -> Tuple[bool, Any]:
    """Whether a YAML value fits the annotation `tp`, and the value converted (lists to tuples, paths)."""
    origin = get_origin(tp)
    if tp is Any:
        return True, value
    if origin is Literal:
        return value in get_args(tp), value
    if origin in (Union, types.UnionType):
        for option in get_args(tp):
            if option is type(None) and value is None:
                return True, None
            ok, converted = _matches(value, option)
            if ok:
                return True, converted
        return False, value
    if origin in (tuple, Tuple):
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            return False, value
        if len(args) == 2 and args[1] is Ellipsis:
            items = [_matches(v, args[0]) for v in value]
        elif len(args) == len(value):
            items = [_matches(v, a) for v, a in zip(value, args)]
        else:
            return False, value
        return all(ok for ok, _ in items), tuple(v for _, v in items)
    if origin in (list, List):
        if not isinstance(value, list):
            return False, value
        items = [_matches(v, get_args(tp)[0] if get_args(tp) else Any) for v in value]
        return all(ok for ok, _ in items), [v for _, v in items]
    if tp is bool:
        return isinstance(value, bool), value
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool), float(value) if isinstance(value, (int, float)) else value
    if tp is str:
        return isinstance(value, str), value
    if tp is Path:
        return isinstance(value, str), Path(value) if isinstance(value, str) else value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return False, value  # a whole sub-config: set its fields one by one instead
    return isinstance(tp, type) and isinstance(value, tp), value


def apply_overrides(config: Any, overrides: Dict[str, Any], where: str) -> None:
    """Set each dotted path of `overrides` on the dataclass tree `config` (checked; see the module docstring)."""
    for key, value in overrides.items():
        obj, parts = config, str(key).split(".")
        chain = [config]  # the objects along the path, to rebuild frozen sub-configs
        for depth, part in enumerate(parts):
            names = [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else []
            if part not in names:
                near = difflib.get_close_matches(part, names, n=1)
                prefix = ".".join(parts[:depth]) or "the trainer config"
                raise ValueError(f"{where}: key {key!r}: {type(obj).__name__} ({prefix}) has no field {part!r}"
                                 + (f" (nearest: {'.'.join(parts[:depth] + [near[0]])})" if near else ""))
            if depth < len(parts) - 1:
                obj = getattr(obj, part)
                chain.append(obj)
        tp = _field_type(obj, parts[-1])
        ok, converted = _matches(value, tp)
        if not ok:
            raise ValueError(f"{where}: key {key!r}: {value!r} does not fit the field's type {getattr(tp, '__name__', tp)}")
        _set_field(chain, parts, converted)


def _set_field(chain: List[Any], parts: List[str], value: Any) -> None:
    """chain[-1].parts[-1] = value; a frozen dataclass on the way is replaced by an updated copy."""
    obj = chain[-1]
    if type(obj).__dataclass_params__.frozen:
        _set_field(chain[:-1], parts[:-1], dataclasses.replace(obj, **{parts[-1]: value}))
    else:
        setattr(obj, parts[-1], value)


def load_presets(folder: Path = CONFIG_ROOT / "methods") -> List[Preset]:
    files = sorted(Path(folder).glob("*.yaml"))
    if not files:
        raise ValueError(f"{folder}: no method presets (*.yaml) found")
    presets = [read_preset(p) for p in files]
    names = [p.name for p in presets]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{folder}: method {dup[0]!r} is named by more than one file")
    return presets


def table_rows(presets: List[Preset], table: int) -> Tuple[str, ...]:
    """The methods of a paper table, in row order."""
    rows = sorted((p.tables[table], p.name) for p in presets if table in p.tables)
    return tuple(name for _, name in rows)


def build(preset: Preset, bases: Dict[str, Callable[[], Any]]):
    """The preset's TrainerConfig: a fresh copy of its base with the overrides applied, named after it."""
    if preset.base not in bases:
        raise ValueError(f"{preset.path}: base {preset.base!r} is not one of {', '.join(sorted(bases))}")
    config = copy.deepcopy(bases[preset.base]())
    config.method_name = preset.name
    apply_overrides(config, preset.overrides, str(preset.path))
    return config

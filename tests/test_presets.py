"""configs/: every method file builds the method registered under its name, from its base and overrides only;
bad keys and values stop with one line; benchmark suites run from their file."""

from __future__ import annotations

import copy
import dataclasses
import json
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from sugar2d_method.presets import CONFIG_ROOT, apply_overrides, build, load_presets, read_preset
from tests.helpers import run_ok


def _flat(obj, prefix: str = "") -> dict:
    """A dataclass tree as {dotted path: leaf value}."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.update(_flat(value, key + "."))
        else:
            out[key] = value
    return out


def test_every_file_is_the_registered_method_of_its_name():
    from sugar2d_method import configs

    presets = load_presets()
    registered = {ep.name: ep.load() for ep in entry_points(group="nerfstudio.method_configs")}
    assert set(registered) == {p.name for p in presets}  # one entry point per file (pyproject.toml)
    for p in presets:
        spec = registered[p.name]
        assert spec.config.method_name == p.name and spec.description == p.description
        assert _flat(spec.config) == _flat(build(p, configs.BASES))


def test_each_method_differs_from_its_base_exactly_by_its_file():
    """The ablation rows and presets are their files: the base's paper defaults plus the listed overrides."""
    from sugar2d_method import configs

    for p in load_presets():
        base, built = _flat(configs.BASES[p.base]()), _flat(configs.METHODS[p.name].config)
        changed = {k for k in base if base[k] != built[k]}
        assert changed <= set(p.overrides) | {"method_name"}, (p.name, changed - set(p.overrides))
        for key, value in p.overrides.items():
            assert built[key] == (tuple(value) if isinstance(value, list) else value), (p.name, key)
    assert configs.ABLATIONS == ("sugar2d-2dgs", "sugar2d-ni", "sugar2d-np", "sugar2d-coarse", "sugar2d")
    assert configs.REFINEMENTS == ("sugar2d", "sugar2d-strict2d", "sugar2d-strict2d-reg")
    assert configs.METHODS["sugar2d"].config.max_num_iterations == 30000  # the paper's defaults, stated once in code


def test_a_typo_stops_with_the_file_the_key_and_the_nearest_field(tmp_path):
    from sugar2d_method import configs

    bad = tmp_path / "typo.yaml"
    bad.write_text("name: x\ndescription: d\nbase: sugar2d\noverrides:\n  pipeline.model.lambda_normal_prio: 0.0\n")
    with pytest.raises(ValueError) as err:
        build(read_preset(bad), configs.BASES)
    msg = str(err.value)
    assert "\n" not in msg and str(bad) in msg and "'pipeline.model.lambda_normal_prio'" in msg
    assert "nearest: pipeline.model.lambda_normal_prior" in msg
    cfg = configs.sugar2d_base()
    with pytest.raises(ValueError, match=r"'pipeline.model.surfel_lowpass': 'gaussian' does not fit"):
        apply_overrides(cfg, {"pipeline.model.surfel_lowpass": "gaussian"}, "f.yaml")
    with pytest.raises(ValueError, match=r"'max_num_iterations': 'many' does not fit"):
        apply_overrides(cfg, {"max_num_iterations": "many"}, "f.yaml")
    with pytest.raises(ValueError, match=r"unknown key 'overides' \(nearest: overrides\)"):
        (tmp_path / "top.yaml").write_text("name: x\ndescription: d\nbase: sugar2d\noverides: {}\n")
        read_preset(tmp_path / "top.yaml")
    (tmp_path / "base.yaml").write_text("name: x\ndescription: d\nbase: nerfacto\n")
    with pytest.raises(ValueError, match=r"base 'nerfacto' is not one of sugar2d, sugar2d-refine"):
        build(read_preset(tmp_path / "base.yaml"), configs.BASES)
    apply_overrides(cfg, {"pipeline.model.background_color": [1, 1, 1]}, "f.yaml")
    assert cfg.pipeline.model.background_color == (1.0, 1.0, 1.0)
    apply_overrides(cfg, {"pipeline.model.density.reset_scale_hold": 7}, "f.yaml")  # a frozen sub-config is rebuilt
    assert cfg.pipeline.model.density.reset_scale_hold == 7 and configs.sugar2d_base().pipeline.model.density.reset_scale_hold == 0


def test_the_preview_budget_is_what_the_demo_trains():
    from sugar2d_method import configs

    preview = copy.deepcopy(configs.METHODS["sugar2d-preview"].config)
    assert preview.max_num_iterations == 800 and preview.stop_after_stage1
    demo = (CONFIG_ROOT.parent / "scripts" / "demo.sh").read_text()
    assert "METHOD=sugar2d-preview" in demo and "ns-train \"$METHOD\"" in demo


def test_suites_load_and_flags_override_them():
    from sugar2d_method.cli.bench import parse_args

    for suite in sorted((CONFIG_ROOT / "bench").glob("*.yaml")):
        a = parse_args(["--suite", str(suite), "--root", "/nowhere"] if "dtu" in suite.name else ["--suite", str(suite), "--scenes", "x"])
        assert a.methods and a.output
    a = parse_args(["--suite", str(CONFIG_ROOT / "bench" / "dtu.yaml"), "--root", "/data", "--methods", "sugar2d",
                    "--max-num-iterations", "7"])
    assert a.methods == ["sugar2d"] and a.max_num_iterations == 7 and a.dataparser_args == "--eval-mode all"
    assert len(a.scenes) == 15 and a.scenes[0] == Path("/data/scan24")


def test_a_bad_suite_key(tmp_path):
    from sugar2d_method.cli.bench import parse_args

    (tmp_path / "s.yaml").write_text("scenes: [a]\nmethod: [sugar2d]\n")
    with pytest.raises(ValueError, match=r"unknown key 'method' \(nearest: methods\)"):
        parse_args(["--suite", str(tmp_path / "s.yaml")])


@pytest.mark.slow
def test_sugar2d_bench_runs_a_tiny_synthetic_suite_from_its_file(tmp_path):
    suite = tmp_path / "tiny.yaml"
    suite.write_text(
        "description: tiny\nscenes:\n  - name: bunny\n    synth: {views: 10, width: 64, height: 48, priors: degraded,"
        " sparse_points_per_view: 80}\nmethods: [sugar2d-2dgs]\nmax_num_iterations: 60\nnormals: false\n")
    exe = Path(sys.executable).parent / "sugar2d-bench"
    run_ok([exe, "--suite", suite, "--root", tmp_path / "scenes", "--output", tmp_path / "out"], tmp_path)
    assert (tmp_path / "scenes" / "bunny" / "gt_mesh.ply").is_file()  # rendered from the suite's synth block
    result = json.loads((tmp_path / "out" / "runs" / "bunny" / "sugar2d-2dgs.result.json").read_text())
    assert result["chamfer"] > 0 and "sugar2d-2dgs" in (tmp_path / "out" / "report.md").read_text()

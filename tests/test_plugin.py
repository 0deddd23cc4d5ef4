"""The nerfstudio plugin is registered, prints its config, and runs on a CPU without flags."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path


BIN = Path(sys.executable).parent


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, **kw)


def test_entry_point_resolves_to_method_with_matching_name():
    from nerfstudio.plugins.types import MethodSpecification

    eps = {ep.name: ep for ep in entry_points(group="nerfstudio.method_configs")}
    spec = eps["sugar2d"].load()
    assert isinstance(spec, MethodSpecification)
    assert spec.config.method_name == "sugar2d"  # ns-eval/ns-export look configs up by method_name
    assert spec.description


def test_ns_train_lists_sugar2d():
    out = run([str(BIN / "ns-train"), "-h"])
    assert out.returncode == 0, out.stderr
    line = next(l for l in out.stdout.splitlines() if "sugar2d" in l)
    assert "2D-SuGaR" in line or "2D-SuGaR" in out.stdout
    from sugar2d_method.configs import ABLATIONS, REFINEMENTS

    for name in (*ABLATIONS, *REFINEMENTS, "sugar2d-refine"):
        assert name in out.stdout


def test_ablation_methods_differ_only_by_their_switches():
    """Table 2 rows add one component each; Table 3 rows change only the stage-2 renderer; stage 2
    receives the trainer's refinement settings."""
    from sugar2d_method import configs
    from sugar2d_method.trainer import refine_config_for

    eps = {ep.name: ep.load().config for ep in entry_points(group="nerfstudio.method_configs")}
    rows = [eps[n] for n in configs.ABLATIONS]
    flags = [(c.pipeline.datamanager.load_priors, c.pipeline.model.init_normals, c.pipeline.model.lambda_normal_prior > 0,
              c.pipeline.model.init_depth_samples, c.pipeline.model.dbscan, not c.stop_after_stage1) for c in rows]
    assert flags == [(False, False, False, False, False, False), (True, True, False, False, False, False),
                     (True, True, True, False, False, False), (True, True, True, True, True, False),
                     (True, True, True, True, True, True)]
    for c, name in zip(rows, configs.ABLATIONS):
        assert c.method_name == name
    full = eps["sugar2d"]
    for name, strict, reg in (("sugar2d", False, False), ("sugar2d-strict2d", True, False), ("sugar2d-strict2d-reg", True, True)):
        cfg = copy.deepcopy(eps[name])  # the registered configs are shared (tyro's defaults): mutate copies
        assert cfg.pipeline.model == full.pipeline.model and not cfg.stop_after_stage1
        assert refine_config_for(cfg).pipeline.model.layer_tolerance_px == 0.0
        cfg.refine_target_faces, cfg.refine_iterations, cfg.refine_layer_tolerance_px = 1234, 56, 2.7
        stage2 = refine_config_for(cfg)
        assert (stage2.pipeline.model.strict_2d, stage2.pipeline.model.strict_2d_regularizers) == (strict, reg)
        assert stage2.pipeline.model.target_faces == 1234 and stage2.max_num_iterations == 56
        assert stage2.pipeline.model.layer_tolerance_px == 2.7
    cfg = copy.deepcopy(eps["sugar2d"])
    cfg.pipeline.model.background_mode, cfg.pipeline.model.background_color, cfg.pipeline.model.seed = "fixed", (1.0, 1.0, 1.0), 3
    cfg.pipeline.model.mask_boundary_px, cfg.pipeline.model.surfel_lowpass = 2, "coverage"
    stage2 = refine_config_for(cfg).pipeline.model
    assert (stage2.background_mode, stage2.background_color, stage2.seed) == ("fixed", (1.0, 1.0, 1.0), 3)
    assert (stage2.mask_boundary_px, stage2.surfel_lowpass) == (2, "coverage")
    assert (stage2.vertex_motion, stage2.mask_rgb_loss) == ("free", False)
    # stage 2's own settings override stage 1's where given
    cfg.refine_background_mode, cfg.refine_mask_rgb_loss, cfg.refine_surfel_lowpass = "random", True, "2dgs"
    cfg.refine_vertex_motion = "normal"
    stage2 = refine_config_for(cfg).pipeline.model
    assert (stage2.background_mode, stage2.mask_rgb_loss, stage2.surfel_lowpass) == ("random", True, "2dgs")
    assert stage2.vertex_motion == "normal" and cfg.pipeline.model.background_mode == "fixed"
    # stage 2 has no learned sky: stage 1's sky is its fixed colour there
    cfg.refine_background_mode, cfg.pipeline.model.background_mode = None, "sky"
    assert refine_config_for(cfg).pipeline.model.background_mode == "fixed"
    assert refine_config_for(copy.deepcopy(eps["sugar2d-unmasked"])).pipeline.model.background_mode == "fixed"
    # the stage-1 mesh's clean-up travels with it (sugar2d-export of the refined mesh keeps the same components)
    assert refine_config_for(copy.deepcopy(eps["sugar2d-unmasked"])).pipeline.model.keep_seen
    assert not refine_config_for(copy.deepcopy(eps["sugar2d"])).pipeline.model.keep_seen


def test_ns_train_sugar2d_parses_the_stage2_flags_the_readme_names():
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion

    from sugar2d_method.trainer import refine_config_for

    cfg = tyro.cli(AnnotatedBaseConfigUnion, args=[
        "sugar2d", "--refine-background-mode", "fixed", "--refine-mask-rgb-loss", "True", "--refine-surfel-lowpass",
        "coverage", "--refine-vertex-motion", "normal", "--refine-strict-2d", "True", "--refine-layer-tolerance-px", "2.7",
        "--refine-target-faces", "500"])
    stage2 = refine_config_for(cfg).pipeline.model
    assert cfg.pipeline.model.background_mode == "auto" and not cfg.pipeline.model.mask_rgb_loss
    assert (stage2.background_mode, stage2.mask_rgb_loss, stage2.surfel_lowpass, stage2.vertex_motion) == (
        "fixed", True, "coverage", "normal")
    assert (stage2.strict_2d, stage2.layer_tolerance_px, stage2.target_faces) == (True, 2.7, 500)


def test_ns_train_sugar2d_help_prints_config():
    out = run([str(BIN / "ns-train"), "sugar2d", "-h"])
    assert out.returncode == 0, out.stderr
    for field in ("--pipeline.model.lambda-normal-prior", "--pipeline.model.schedule.dbscan-at", "--stop-after-stage1", "--machine.device-type"):
        assert field in out.stdout
    assert "cpu" in out.stdout  # device default on this GPU-less machine


def test_cpu_defaults():
    import torch

    from sugar2d_method.configs import sugar2d

    if not torch.cuda.is_available():
        assert sugar2d.config.machine.device_type == "cpu"
    dm = sugar2d.config.pipeline.datamanager
    assert dm.cache_images == "gpu"  # "gpu" means the training device; "cpu" would pin_memory()


def test_rasterizer_imports_and_renders_without_nerfstudio():
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('nerfstudio', 'sugar2d_method', 'gsplat'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import torch, rasterizer_cuda\n"
        "K = torch.tensor([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]])\n"
        "r = rasterizer_cuda.rasterize_surfels(torch.tensor([[0.0, 0, 2]]), torch.tensor([[1.0, 0, 0, 0]]),\n"
        "    torch.tensor([[0.2, 0.2]]), torch.tensor([0.9]), torch.ones(1, 3), torch.eye(4), K, 16, 16)\n"
        "assert r.alpha.max() > 0.5\n"
        "assert not any(m.startswith('nerfstudio') for m in sys.modules)\n"
        "print('ok')\n"
    )
    out = run([sys.executable, "-c", code])
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"

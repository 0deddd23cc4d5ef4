"""The stage-1 model trains, densifies, and resumes exactly like an uninterrupted run.

The training loop below follows nerfstudio 1.1.5's Trainer: optimizers are built from the model's
parameter groups *before* a checkpoint is loaded, then model, optimizers and schedulers load it.
"""

from __future__ import annotations

import copy
from typing import Optional

import numpy as np
import pytest
import torch
from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.engine.callbacks import TrainingCallbackAttributes, TrainingCallbackLocation
from nerfstudio.engine.optimizers import Optimizers

from sugar2d_method.configs import sugar2d
from sugar2d_method.stage1.density import DensityConfig, densify_and_prune
from sugar2d_method.stage1.facet_split import facet_candidates
from sugar2d_method.stage1.model import Sugar2DModelConfig
from tests.helpers import look_at_c2w_gl

W, H = 24, 18
TOTAL = 300  # schedule length: densify every step from 5 (paper interval scaled), opacity reset at 30, SH +1 every 10


def _cameras() -> Cameras:
    c2ws = np.stack([look_at_c2w_gl(np.array([3 * np.cos(a), 3 * np.sin(a), 1.0]))[:3] for a in (0.0, 0.7, 1.4)])
    return Cameras(camera_to_worlds=torch.tensor(c2ws, dtype=torch.float32), fx=20.0, fy=20.0, cx=W / 2, cy=H / 2,
                   width=W, height=H, camera_type=CameraType.PERSPECTIVE)


def _model(seed: int = 0, metadata: Optional[dict] = None, **overrides):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.randn(150, 3, generator=g) * 0.5
    rgb = (torch.rand(150, 3, generator=g) * 255).to(torch.uint8)
    cfg = Sugar2DModelConfig(**{"init_depth_samples": False, "init_normals": False, "lambda_normal_prior": 0.0,
                                "dbscan": True, "densify_window": "scaled", **overrides})
    return cfg.setup(scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=3, metadata=metadata or {},
                     seed_points=(xyz, rgb))


def _targets(cameras: Cameras) -> list:
    """Images of another random surfel set: something the model can fit."""
    truth = _model(seed=1)
    with torch.no_grad():
        truth.gauss_params["opacities"].fill_(2.0)
        truth.gauss_params["scales"].add_(1.0)
    truth.eval()
    return [{"image": (truth.get_outputs_for_camera(cameras[i : i + 1])["rgb"] * 255).round().to(torch.uint8)}
            for i in range(len(cameras))]


def _setup(model):
    optimizers = Optimizers(copy.deepcopy(sugar2d.config.optimizers), model.get_param_groups())
    return optimizers


def _callbacks(model, optimizers):
    model.configure_schedule(TOTAL)
    return model.get_training_callbacks(TrainingCallbackAttributes(optimizers=optimizers, grad_scaler=None,
                                                                   pipeline=None, trainer=None))


def _train(model, optimizers, callbacks, start: int, stop: int, cameras, targets) -> list:
    losses = []
    for step in range(start, stop):
        for cb in callbacks:
            cb.run_callback_at_location(step, TrainingCallbackLocation.BEFORE_TRAIN_ITERATION)
        optimizers.zero_grad_all()
        i = step % len(cameras)
        outputs = model.get_outputs(cameras[i : i + 1])
        loss_dict = model.get_loss_dict(outputs, targets[i])
        sum(loss_dict.values()).backward()
        optimizers.optimizer_step_all()
        optimizers.scheduler_step_all(step)
        for cb in callbacks:
            cb.run_callback_at_location(step, TrainingCallbackLocation.AFTER_TRAIN_ITERATION)
        losses.append(float(loss_dict["photometric"]))
    return losses


def _checkpoint(model, optimizers, step: int, path) -> dict:
    torch.save({"step": step, "model": model.state_dict(),
                "optimizers": {k: v.state_dict() for k, v in optimizers.optimizers.items()},
                "schedulers": {k: v.state_dict() for k, v in optimizers.schedulers.items()}}, path)
    return torch.load(path, map_location="cpu")  # weights_only (torch >= 2.6) must accept it


def test_training_reduces_the_loss_and_changes_the_surfel_count():
    cameras, targets = _cameras(), _targets(_cameras())
    model = _model()
    optimizers = _setup(model)
    losses = _train(model, optimizers, _callbacks(model, optimizers), 0, 40, cameras, targets)
    assert np.mean(losses[24:30]) < 0.9 * np.mean(losses[:6])  # deterministic on CPU
    assert np.mean(losses[31:37]) > np.mean(losses[24:30])  # the opacity reset at step 30 (of 300) shows
    assert model.num_points != 150
    for name, opt in optimizers.optimizers.items():
        p = model.gauss_params[name]
        assert opt.param_groups[0]["params"][0] is p
        assert opt.state[p]["exp_avg"].shape == p.shape


@pytest.mark.parametrize("reset", [True, False])
def test_opacity_reset_can_be_switched_off(reset):
    cameras, targets = _cameras(), _targets(_cameras())
    model = _model(density=DensityConfig(opacity_reset=reset))
    optimizers = _setup(model)
    _train(model, optimizers, _callbacks(model, optimizers), 0, 31, cameras, targets)  # the reset is at step 30
    top = float(torch.sigmoid(model.gauss_params["opacities"]).max())
    assert (top <= 0.01 + 1e-6) if reset else (top > 0.05)


def test_scales_are_held_after_each_opacity_reset():
    cameras, targets = _cameras(), _targets(_cameras())
    model = _model(density=DensityConfig(reset_scale_hold=5))
    optimizers = _setup(model)
    callbacks = _callbacks(model, optimizers)
    assert [model.scales_held(t) for t in (30, 31, 35, 36, 61)] == [False, True, True, False, True]  # resets at 30, 60

    def adam_steps(name: str) -> int:
        return int(optimizers.optimizers[name].state[model.gauss_params[name]]["step"])

    _train(model, optimizers, callbacks, 0, 31, cameras, targets)  # through the reset after step 30
    held = adam_steps("scales"), adam_steps("means")
    _train(model, optimizers, callbacks, 31, 36, cameras, targets)
    assert adam_steps("scales") == held[0] and adam_steps("means") == held[1] + 5  # steps 31-35 left the scales
    _train(model, optimizers, callbacks, 36, 37, cameras, targets)
    assert adam_steps("scales") == held[0] + 1
    paper = _model()
    paper.configure_schedule(TOTAL)
    assert paper.last_reset(31) == 30 and not paper.scales_held(31)  # 2DGS: a reset, no hold


def test_densification_window_is_one_pass_over_the_training_views():
    model = _model(densify_window="auto")  # the default on a scene without masks: 3 training views
    model.configure_schedule(TOTAL)
    assert model.schedule.densify_interval == 3
    masked = _model(densify_window="auto", metadata={"has_masks": True})  # with masks: the scaled interval
    masked.configure_schedule(TOTAL)
    assert masked.schedule.densify_interval == 1
    assert _model().schedule.densify_interval == 100  # no run length yet: the paper's 30k schedule
    with pytest.raises(ValueError, match="densify_window"):
        _model(densify_window="sometimes")


def test_resume_matches_an_uninterrupted_run(tmp_path):
    cameras, targets = _cameras(), _targets(_cameras())
    torch.manual_seed(0)
    ref = _model()
    ref_opt = _setup(ref)
    ref_cbs = _callbacks(ref, ref_opt)
    _train(ref, ref_opt, ref_cbs, 0, 20, cameras, targets)
    ckpt = _checkpoint(ref, ref_opt, 19, tmp_path / "step-19.ckpt")
    at_save = {k: v.detach().clone() for k, v in ref.gauss_params.items()}
    _train(ref, ref_opt, ref_cbs, 20, 40, cameras, targets)

    resumed = _model()  # fresh model: 150 surfels, the checkpoint has another count
    opt = _setup(resumed)  # nerfstudio builds optimizers before loading
    assert ckpt["model"]["gauss_params.means"].shape[0] != resumed.num_points
    resumed.load_state_dict(ckpt["model"])
    opt.load_optimizers(ckpt["optimizers"])
    opt.load_schedulers(ckpt["schedulers"])
    cbs = _callbacks(resumed, opt)
    _train(resumed, opt, cbs, 20, 40, cameras, targets)

    assert not torch.allclose(resumed.gauss_params["means"][: len(at_save["means"])].detach()[:10], at_save["means"][:10])
    assert resumed.num_points == ref.num_points
    for name in ref.gauss_params:
        torch.testing.assert_close(resumed.gauss_params[name].detach(), ref.gauss_params[name].detach(),
                                   rtol=1e-5, atol=1e-6)
    assert opt.optimizers["means"].param_groups[0]["lr"] == pytest.approx(ref_opt.optimizers["means"].param_groups[0]["lr"])


def test_outputs_for_the_viewer_and_eval():
    model = _model()
    model.eval()
    out = model.get_outputs_for_camera(_cameras()[0:1])
    for key in ("rgb", "accumulation", "depth", "expected_depth", "normal", "depth_normal", "distortion"):
        assert out[key].shape[:2] == (H, W) and out[key].dim() == 3, key
    assert 0 <= float(out["normal"].min()) and float(out["normal"].max()) <= 1
    metrics, images = model.get_image_metrics_and_images(out, {"image": torch.zeros(H, W, 3, dtype=torch.uint8)})
    assert set(metrics) == {"psnr", "ssim"}
    assert {"img", "normal", "depth", "distortion"} <= set(images)


def test_surfel_lowpass_reaches_the_renderer():
    # sub-pixel surfels: 2DGS's filter paints each as a ~1 px blob, the footprint-scaled one does not,
    # and without a filter only the pixel centres inside a footprint see it
    alpha = {}
    for lowpass in ("2dgs", "coverage", "none"):
        model = _model(surfel_lowpass=lowpass)
        with torch.no_grad():
            model.gauss_params["scales"].sub_(4.0)
            model.gauss_params["opacities"].fill_(2.0)
        model.eval()
        alpha[lowpass] = float(model.get_outputs_for_camera(_cameras()[0:1])["accumulation"].sum())
    assert alpha["coverage"] < 0.5 * alpha["2dgs"]
    assert alpha["none"] < alpha["coverage"]


def test_layer_tolerance_px_is_relative_to_the_focal_length(monkeypatch):
    import sugar2d_method.stage1.model as stage1_model
    seen = []
    real = stage1_model.rasterize_surfels

    def spy(*args, **kwargs):
        seen.append((kwargs["layer_tolerance"], kwargs["layer_anchor"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(stage1_model, "rasterize_surfels", spy)
    cameras = _cameras()[0:1]
    for px, anchor in ((0.0, "nearest"), (3.0, "nearest"), (3.0, "median")):
        model = _model(layer_tolerance_px=px, layer_anchor=anchor)
        model.eval()
        model.get_outputs_for_camera(cameras)
    fx = float(cameras.fx.reshape(-1)[0])
    assert seen == [(0.0, "nearest"), (pytest.approx(3.0 / fx), "nearest"), (pytest.approx(3.0 / fx), "median")]


def test_dbscan_runs_unless_masks_composite_a_random_background():
    def prunes(model) -> bool:
        return any(cb.func == model.dbscan_prune for cb in _callbacks(model, _setup(model)))

    masked = {"has_masks": True}
    assert prunes(_model()) and prunes(_model(metadata={"has_masks": False}))  # unmasked: the paper's pruning
    assert prunes(_model(metadata=masked, background_mode="fixed"))  # masks do not reach the target
    assert not prunes(_model(metadata=masked))  # "auto" background on a masked scene is random
    assert not prunes(_model(metadata=masked, background_mode="random"))
    assert prunes(_model(metadata=masked, dbscan_with_masks=True))
    assert not prunes(_model(dbscan=False))


def test_random_background_renders_and_targets_the_same_colour():
    """Training with a random background: empty pixels render the step's colour and the target takes it
    outside the mask; inside the mask and at eval the image and the fixed background are used."""
    model = _model(background_mode="random")
    model.train()
    camera = _cameras()[0:1]
    image = torch.full((H, W, 3), 128, dtype=torch.uint8)
    mask = torch.zeros(H, W, 1, dtype=torch.bool)
    mask[: H // 2] = True
    outs = []
    for step in (4, 5):
        model.step = step
        out = model.get_outputs(camera)
        bg = out["background"]
        target = model._gt({"image": image, "mask": mask}, out)
        assert torch.allclose(target[~mask[..., 0]], bg.expand(int((~mask).sum()), 3))
        assert torch.allclose(target[mask[..., 0]], torch.full((int(mask.sum()), 3), 128 / 255))
        outs.append(out)
    (a, b), alpha = outs, outs[0]["accumulation"].detach()
    assert not torch.equal(a["background"], b["background"])
    assert float((1 - alpha).max()) > 0.1  # some pixels show the background
    assert torch.allclose(a["rgb"] - b["rgb"], (1 - alpha) * (a["background"] - b["background"]), atol=1e-5)
    model.eval()
    out = model.get_outputs_for_camera(camera)
    assert "background" not in out
    assert torch.equal(model._gt({"image": image, "mask": mask}, out)[~mask[..., 0]], torch.zeros(int((~mask).sum()), 3))


def test_mask_boundary_pixels_leave_the_photometric_loss():
    """With `mask_boundary_px`, what the image holds next to the mask's edge no longer changes Lp;
    without it, it does."""
    camera = _cameras()[0:1]
    mask = torch.zeros(H, W, 1, dtype=torch.bool)
    mask[: H // 2] = True
    edge = torch.zeros(H, W, 1, dtype=torch.bool)
    edge[H // 2 - 1 : H // 2 + 1] = True  # the rows either side of the edge
    plain = torch.full((H, W, 3), 128, dtype=torch.uint8)
    fringed = torch.where(edge, torch.zeros_like(plain), plain)

    def loss(px: int, image) -> float:
        model = _model(background_mode="random", mask_boundary_px=px)
        model.train()
        model.step = 3
        out = model.get_outputs(camera)
        return float(model.get_loss_dict(out, {"image": image, "mask": mask})["photometric"])

    assert loss(1, plain) == pytest.approx(loss(1, fringed), abs=1e-7)
    assert abs(loss(0, plain) - loss(0, fringed)) > 1e-3


def test_priors_required_unless_turned_off():
    with pytest.raises(ValueError, match="need prior maps"):
        Sugar2DModelConfig().setup(scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=1,
                                   metadata={}, seed_points=(torch.zeros(10, 3), torch.zeros(10, 3)))
    with pytest.raises(ValueError, match=r"pipeline.model: densify_weighting curvature need prior maps"):
        Sugar2DModelConfig(init_depth_samples=False, init_normals=False, lambda_normal_prior=0.0,
                           densify_weighting="curvature").setup(
            scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=1, metadata={},
            seed_points=(torch.zeros(10, 3), torch.zeros(10, 3)))
    with pytest.raises(ValueError, match="fewer than 4"):
        Sugar2DModelConfig(init_depth_samples=False, init_normals=False, lambda_normal_prior=0.0).setup(
            scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=1, metadata={})


def test_the_views_window_can_be_a_fraction_of_a_pass():
    def interval(passes: float, total: int) -> int:
        cfg = Sugar2DModelConfig(init_depth_samples=False, init_normals=False, lambda_normal_prior=0.0,
                                 densify_window="views", densify_window_passes=passes)
        model = cfg.setup(scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=44, metadata={},
                          seed_points=(torch.randn(150, 3), torch.zeros(150, 3, dtype=torch.uint8)))
        model.configure_schedule(total)
        return model.schedule.densify_interval

    assert (interval(1.0, 1000), interval(0.5, 1000), interval(0.25, 1000)) == (44, 22, 11)
    assert interval(0.01, 1000) == 3  # never shorter than the paper's proportions
    assert interval(0.5, 30000) == 100  # a 30k run keeps the paper's interval
    with pytest.raises(ValueError, match="densify_window_passes: expected a positive fraction"):
        interval(0.0, 1000)


@pytest.mark.parametrize("option", [{"init_drop_unconfirmed": True}, {"init_sweep_surface": "chord"}, {"init_sweep_min_ncc": 0.7},
                                    {"init_sweep_fill": "neighbours"}])
def test_the_plane_sweep_options_need_the_photometric_correction(option):
    name = next(iter(option))
    with pytest.raises(ValueError, match=f"{name}: needs init_depth_correction 'photometric'"):
        Sugar2DModelConfig(**option).setup(scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=1,
                                           metadata={"prior_views": lambda: []},
                                           seed_points=(torch.zeros(10, 3), torch.zeros(10, 3)))


def test_the_confidence_weight_needs_confidence_maps():
    with pytest.raises(ValueError, match="normal_prior_confidence: the scene's priors have no normal confidence"):
        Sugar2DModelConfig(normal_prior_confidence=True).setup(
            scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=1,
            metadata={"prior_views": lambda: [], "has_prior_confidence": False},
            seed_points=(torch.zeros(10, 3), torch.zeros(10, 3)))


def _with_prior_normals(targets: list, curved: bool) -> list:
    """The targets with an image index and a prior normal map: one tilt everywhere, or bending across."""
    out = []
    for i, target in enumerate(targets):
        angle = np.linspace(-1.2, 1.2, W)[None, :].repeat(H, 0) if curved else np.full((H, W), 0.3)
        normal = np.stack([np.sin(angle), np.zeros_like(angle), -np.cos(angle)], -1)
        out.append({**target, "image_idx": i, "prior_normal": torch.tensor(normal, dtype=torch.float32)})
    return out


@pytest.mark.parametrize("curved", [False, True])
def test_curvature_weighting_scales_the_densification_statistic(curved):
    """Flat prior normals: the weights are 1, the statistic 2DGS's; curved ones change it."""
    cameras = _cameras()
    targets = _with_prior_normals(_targets(cameras), curved)
    stats = {}
    for weighting in ("gradient", "curvature"):
        model = _model(metadata={"prior_views": lambda: []}, densify_weighting=weighting)
        optimizers = _setup(model)
        _train(model, optimizers, _callbacks(model, optimizers), 0, 4, cameras, targets)  # before the first densification
        stats[weighting] = model.density_stats.grad_sum.clone()
    assert stats["gradient"].abs().sum() > 0
    if curved:
        assert not torch.allclose(stats["curvature"], stats["gradient"])
    else:
        torch.testing.assert_close(stats["curvature"], stats["gradient"])


@pytest.mark.parametrize("curved", [False, True])
def test_the_facet_split_follows_the_prior_normals_curvature(curved):
    """Each step adds the view's sagitta of the visible surfels to the statistic: none where the prior
    normals do not bend; where they do, the densification splits opaque surfels for it."""
    cameras = _cameras()
    targets = _with_prior_normals(_targets(cameras), curved)
    model = _model(metadata={"prior_views": lambda: []}, density=DensityConfig(facet_sagitta_px=0.05, facet_min_sigma_px=0.0))
    optimizers = _setup(model)
    _train(model, optimizers, _callbacks(model, optimizers), 0, 4, cameras, targets)  # before the first densification
    assert model.density_stats.count.sum() > 0 and model.density_stats.sigma_px_sum.sum() > 0
    if not curved:
        assert model.density_stats.sagitta_sum.abs().max() == 0
        return
    assert model.density_stats.sagitta_sum.max() > 0
    with torch.no_grad():
        model.gauss_params["opacities"].fill_(3.0)  # opaque: split candidates
    n = model.num_points
    counts = densify_and_prune(model.gauss_params, model.optimizers, model.density_stats, model.config.density,
                               model.extent, prune_opacity=False, size_prune=False, generator=torch.Generator().manual_seed(0),
                               facet=facet_candidates(model.gauss_params, model.density_stats, model.config.density))
    assert counts["facet_split"] > 0 and model.num_points == n + counts["cloned"] + counts["split"] + counts["facet_split"]


def test_the_facet_split_needs_prior_maps_and_sane_settings():
    with pytest.raises(ValueError, match="density.facet_sagitta_px need prior maps"):
        _model(density=DensityConfig(facet_sagitta_px=0.1))
    with pytest.raises(ValueError, match="facet_sagitta_px / facet_min_sigma_px: expected values >= 0"):
        _model(density=DensityConfig(facet_sagitta_px=-0.1))


def test_opacity_entropy_runs_after_densification_then_prunes_the_half_transparent():
    cameras, targets = _cameras(), _targets(_cameras())
    model = _model(lambda_opacity_entropy=0.1)
    optimizers = _setup(model)
    callbacks = _callbacks(model, optimizers)
    s = model.schedule
    assert (s.densify_until, s.entropy_until) == (150, 170)  # 15000 and 17000 of 30000, scaled to 300
    assert not model.opacity_entropy_active(149) and model.opacity_entropy_active(150) and not model.opacity_entropy_active(170)
    _train(model, optimizers, callbacks, 0, 160, cameras, targets)
    model.step = 160
    outputs = model.get_outputs(cameras[0:1])
    assert "opacity_entropy" in model.get_loss_dict(outputs, targets[0])
    _train(model, optimizers, callbacks, 160, 171, cameras, targets)
    assert (torch.sigmoid(model.gauss_params["opacities"]) >= 0.5).all()
    assert model.num_points > 0
    model.step = 171
    outputs = model.get_outputs(cameras[0:1])
    assert "opacity_entropy" not in model.get_loss_dict(outputs, targets[0])


def test_depth_normal_edge_cos_leaves_the_depth_jumps_out_of_lc():
    """With `depth_normal_edge_cos`, the training outputs carry Lc's per-pixel weight (0 across the
    random surfels' depth jumps) and Lc is that weighted mean; without it Lc is the paper's plain mean."""
    camera = _cameras()[0:1]
    image = torch.full((H, W, 3), 128, dtype=torch.uint8)

    def lc(edge_cos: float):
        model = _model(depth_normal_edge_cos=edge_cos)
        model.train()
        model.step = model.schedule.depth_normal_from
        out = model.get_outputs(camera)
        return out, float(model.get_loss_dict(out, {"image": image})["depth_normal"])

    plain_out, plain = lc(0.0)
    edged_out, edged = lc(0.3)
    assert "depth_normal_weight" not in plain_out
    weight = edged_out["depth_normal_weight"][..., 0]
    assert 0 < int((weight == 0).sum()) < weight.numel()
    err = 1 - (edged_out["normal_world"] * edged_out["depth_normal_world"]).sum(-1)
    assert edged == pytest.approx(0.05 * float((err * weight).mean()), rel=1e-5)
    assert plain == pytest.approx(0.05 * float(err.mean()), rel=1e-5)  # the same surfels and camera
    assert edged < plain


def test_the_multiview_term_starts_with_lc_and_reaches_the_surfels():
    """`lambda_multiview`: the training views come from the datamanager's cache and cameras; the
    term joins the loss at λc's start and its gradient reaches the surfel positions."""
    from types import SimpleNamespace

    from sugar2d_method.data.datamanager import Sugar2DDataManager
    from sugar2d_method.stage1.multiview import TrainingViews

    cameras = _cameras()
    targets = [{**t, "image_idx": i} for i, t in enumerate(_targets(cameras))]
    model = _model(lambda_multiview=0.15)
    with torch.no_grad():  # opaque, so the rendering has pixels the term uses
        model.gauss_params["opacities"].fill_(2.0)
        model.gauss_params["scales"].add_(1.0)
    datamanager = SimpleNamespace(train_dataset=SimpleNamespace(cameras=cameras), cached_train=targets)
    model.training_views = TrainingViews.from_arrays(*zip(*Sugar2DDataManager.training_photos(datamanager)), "cpu")
    assert model.training_views.grey.shape == (3, H, W) and float(model.training_views.grey.max()) <= 1.0
    model.train()
    model.step = model.schedule.depth_normal_from - 1
    middle = cameras[1:2]  # the view with two neighbours within 60 degrees (the term compares the best two)
    assert "multiview" not in model.get_loss_dict(model.get_outputs(middle), targets[1])
    model.step += 1
    loss = model.get_loss_dict(model.get_outputs(middle), targets[1])["multiview"]
    assert 0 < float(loss) <= 0.15 * 2
    loss.backward()
    assert float(model.gauss_params["means"].grad.abs().sum()) > 0


@pytest.mark.parametrize("overrides", [{"lambda_multiview": -0.1}, {"lambda_multiview": 0.1, "multiview_pixels": 0}])
def test_a_bad_multiview_setting_is_refused(overrides):
    with pytest.raises(ValueError, match="lambda_multiview"):
        _model(**overrides)


def test_a_checkpoint_without_the_facet_statistics_loads():
    """Checkpoints written before the facet split have no sagitta / sigma statistics: they load with zeros."""
    state = {k: v for k, v in _model().state_dict().items()
             if k not in ("density_stats.sagitta_sum", "density_stats.sigma_px_sum")}
    model = _model(seed=3)
    model.load_state_dict(state)
    assert model.density_stats.sagitta_sum.shape == model.density_stats.count.shape
    assert model.density_stats.sagitta_sum.abs().sum() == 0

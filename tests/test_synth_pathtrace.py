"""sugar2d-synth --renderer pathtrace: Mitsuba photos consistent with the exact GT, realistic priors,
and the evaluation of scenes with a ground (object crop, ground flatness)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sugar2d_method.eval.object_crop import ObjectRegion, compare_in_region, crop_object, ground_flatness
from sugar2d_method.eval.oracle import frame_camera, oracle
from sugar2d_method.synth.scene import SynthConfig, write_scene

pytest.importorskip("mitsuba")

TINY = dict(renderer="pathtrace", views=4, width=64, height=48, spp=4, sparse_points_per_view=60)


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pathtrace") / "bunny"
    write_scene(out, SynthConfig(**TINY, priors="realistic"))
    return out


def test_layout_ground_sky_and_unreferenced_masks(scene):
    meta = json.loads((scene / "transforms.json").read_text())
    synth = meta["sugar2d_synth"]
    assert synth["background"] == "plane" and synth["masks"] == "written" and synth["renderer"] == "pathtrace"
    assert "ground" in synth and len(synth["object_bbox"]) == 2
    blue_skies = 0
    for frame in meta["frames"]:
        assert "mask_path" not in frame  # the method sees no mask, as with photos
        stem = Path(frame["file_path"]).stem
        assert (scene / "masks" / f"{stem}.png").is_file()
        rgb = np.asarray(Image.open(scene / frame["file_path"])).astype(float)
        depth = np.load(scene / "gt" / "depth" / f"{stem}.npy")
        assert (depth > 0).mean() > 0.5  # ground and object; beyond the ground's edge (low views): no surface
        if (depth[0] == 0).all():  # a view whose top row is sky
            blue_skies += rgb[0, :, 2].mean() > rgb[0, :, 0].mean() + 10
    assert blue_skies >= 1


def test_same_seed_same_photos(tmp_path, scene):
    write_scene(tmp_path / "again", SynthConfig(**TINY, priors="realistic"))
    for p in sorted((scene / "images").iterdir()):
        assert p.read_bytes() == (tmp_path / "again" / "images" / p.name).read_bytes()


def test_a_diffuse_object_has_no_highlights(tmp_path, scene):
    write_scene(tmp_path / "diffuse", SynthConfig(**TINY, specular=0.0))
    meta = json.loads((tmp_path / "diffuse" / "transforms.json").read_text())
    assert meta["sugar2d_synth"]["specular"] == 0.0
    brighter = []
    for frame in meta["frames"]:
        mask = np.asarray(Image.open(scene / "masks" / f"{Path(frame['file_path']).stem}.png")) > 127
        shiny = np.asarray(Image.open(scene / frame["file_path"])).astype(float)[mask].mean()
        matte = np.asarray(Image.open(tmp_path / "diffuse" / frame["file_path"])).astype(float)[mask].mean()
        brighter.append(shiny - matte)
    assert min(brighter) > 1.0  # the specular layer only adds light (same object, lights, cameras)


def test_gt_depth_is_the_depth_of_what_mitsuba_renders(scene):
    import mitsuba as mi

    from sugar2d_method.synth.pathtrace import PathTracedRenderer, PathTraceSettings
    from sugar2d_method.synth.render import SceneRenderer  # noqa: F401 (the GT side)
    from sugar2d_method.synth.meshes import load_gt_mesh
    from sugar2d_method.synth.scene import PLANE_TEXTURE, photo

    meta = json.loads((scene / "transforms.json").read_text())
    renderer = PathTracedRenderer(load_gt_mesh("bunny"), photo("astronaut"), photo(PLANE_TEXTURE), PathTraceSettings(spp=1))
    frame = meta["frames"][0]
    K, c2w = frame_camera(meta, frame)
    to_world = c2w @ np.diag([-1.0, -1.0, 1.0, 1.0])
    sensor = {"type": "perspective", "fov_axis": "x", "fov": float(np.degrees(2 * np.arctan(32 / K[0, 0]))),
              "to_world": mi.ScalarTransform4f(to_world.tolist()),
              "film": {"type": "hdrfilm", "width": 64, "height": 48, "pixel_format": "luminance", "rfilter": {"type": "box"}},
              "sampler": {"type": "stratified", "sample_count": 64}}
    d = {**renderer.scene_dict, "sensor": sensor, "integrator": {"type": "aov", "aovs": "d:depth"}}
    ray_depth = np.array(mi.render(mi.load_dict(d)))[..., 0]  # mean distance along the ray over the pixel
    gt = np.load(scene / "gt" / "depth" / f"{Path(frame['file_path']).stem}.npy")
    xs, ys = np.meshgrid(np.arange(64) + 0.5, np.arange(48) + 0.5)
    ray_len = np.sqrt(((xs - K[0, 2]) / K[0, 0]) ** 2 + ((ys - K[1, 2]) / K[1, 1]) ** 2 + 1)
    both = (gt > 0) & (ray_depth > 0)
    assert ((gt > 0) == (ray_depth > 0)).mean() > 0.97  # the same silhouette and horizon, up to pixel coverage
    rel = np.abs(ray_depth[both] / (gt[both] * ray_len[both]) - 1)
    assert np.median(rel) < 5e-3  # a half-pixel offset would give ~7e-3 on the ground (1.4% per row here)


def test_realistic_priors_are_aligned_and_say_nothing_about_the_sky(scene):
    manifest = json.loads((scene / "priors" / "manifest.json").read_text())
    assert manifest["source"] == "import" and manifest["depth_kind"] == "relative"
    errors, sky_dropped = [], []
    for stem, entry in manifest["images"].items():
        gt = np.load(scene / "gt" / "depth" / f"{stem}.npy")
        raw = np.load(scene / "priors_raw" / "depth" / f"{stem}.npy")
        prior = np.load(scene / "priors" / "depth" / f"{stem}.npy")
        assert (raw > 0).all()  # the network gives the sky a depth ...
        if (gt == 0).any():
            sky_dropped.append((prior[gt == 0] == 0).mean())  # ... which the far limit drops
        ok = (gt > 0) & (prior > 0)
        errors.append(np.median(np.abs(prior[ok] / gt[ok] - 1)))
        assert not entry["fallback"]
    assert np.median(errors) < 0.08  # a few % of smooth distortion remain: the point of realistic priors
    assert sky_dropped and min(sky_dropped) > 0.9  # (edges blur into a few pixels)


def test_flatness_of_a_plane_and_of_a_bumpy_one():
    region = ObjectRegion(np.array([-1.0, 0.0, -1.0]), np.array([1.0, 2.0, 1.0]), 0.0)
    n = 201
    x, z = np.meshgrid(np.linspace(-4, 4, n), np.linspace(-4, 4, n))
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            faces += [[a, a + n, a + 1], [a + 1, a + n, a + n + 1]]
    faces = np.array(faces)
    flat = np.stack([x.ravel(), np.zeros(n * n), z.ravel()], 1)
    assert ground_flatness(flat, faces, region, 50000).rms == pytest.approx(0.0, abs=1e-9)
    bumpy = flat.copy()
    bumpy[:, 1] = 0.02 * np.sin(2 * np.pi * x.ravel() / 0.4)
    f = ground_flatness(bumpy, faces, region, 100000)
    assert f.rms == pytest.approx(0.02 / np.sqrt(2), rel=0.05) and f.samples > 1000
    assert f.rms_rel == pytest.approx(f.rms / np.sqrt(12))
    assert crop_object(flat, faces, region).size == 0  # the ground is not the object


def test_oracle_and_eval_crop_the_object_and_measure_the_ground(scene, tmp_path):
    import open3d as o3d

    from sugar2d_method.mesh.tsdf import TSDFConfig

    m, _, mesh = oracle(scene, TSDFConfig(voxel_size=0.04, sdf_trunc=0.2), samples=20000)  # voxels as coarse as 64x48 pixels
    meta = json.loads((scene / "transforms.json").read_text())
    region = ObjectRegion.from_meta(meta)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    assert len(crop_object(v, f, region)) < len(f)  # the fused mesh has ground the crop removes
    assert m.fscore_1 > 0.8  # the object part agrees with the GT object (tiny 64x48 views)
    flat = ground_flatness(v, f, region, 20000)
    assert flat.samples > 100 and flat.rms_rel < 0.01  # exact depth fuses a flat ground
    gt = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply"))
    m2, flat2 = compare_in_region(np.asarray(gt.vertices), np.asarray(gt.triangles), v, f, region, samples=20000)
    assert flat2 is not None and m2.chamfer == pytest.approx(m.chamfer, rel=0.2)


def test_bad_options(tmp_path):
    with pytest.raises(ValueError, match="--poses sfm: the cameras come from SfM, so it needs --sfm pycolmap"):
        write_scene(tmp_path / "a", SynthConfig(**TINY, poses="sfm"))
    with pytest.raises(ValueError, match="--specular: expected the object's specular amount in"):
        write_scene(tmp_path / "c", SynthConfig(**{**TINY, "specular": 2.0}))
    with pytest.raises(ValueError, match="--spp 0"):
        write_scene(tmp_path / "b", SynthConfig(**{**TINY, "spp": 0}))
    assert list(tmp_path.iterdir()) == []


def test_eval_mesh_with_the_scene_reports_the_crop_and_the_ground(scene, tmp_path):
    import subprocess
    import sys

    import open3d as o3d

    from sugar2d_method.mesh.tsdf import TSDFConfig

    _, _, mesh = oracle(scene, TSDFConfig(voxel_size=0.04, sdf_trunc=0.2), samples=5000)
    o3d.io.write_triangle_mesh(str(tmp_path / "pred.ply"), mesh)
    exe = str(Path(sys.executable).parent / "sugar2d-eval")
    args = [exe, "mesh", "--gt", str(scene / "gt_mesh.ply"), "--pred", str(tmp_path / "pred.ply"), "--samples", "5000"]
    out = subprocess.run(args + ["--scene", str(scene), "--json", "-"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["ground_samples"] > 0 and result["ground_rms_rel"] < 0.01 and result["fscore_1"] > 0.8
    # the systematic error in training pixels at the object: one pixel = camera distance / focal length
    meta = json.loads((scene / "transforms.json").read_text())
    box = np.asarray(meta["sugar2d_synth"]["object_bbox"])
    dist = [np.linalg.norm(np.asarray(fr["transform_matrix"])[:3, 3] - box.mean(0)) for fr in meta["frames"]]
    assert result["pixel_size"] == pytest.approx(np.median(dist) / meta["fl_x"], rel=1e-6)
    assert result["signed_offset_median_px"] == pytest.approx(result["signed_offset_median"] / result["pixel_size"])
    assert 0 < result["inside_fraction"] < 1
    # a run trained at half resolution: its pixels are twice as large, the offset half as many of them
    half = json.loads(subprocess.run(args + ["--scene", str(scene), "--res-scale", "0.5", "--json", "-"],
                                     capture_output=True, text=True).stdout)
    assert half["pixel_size"] == pytest.approx(2 * result["pixel_size"])
    assert half["signed_offset_median_px"] == pytest.approx(result["signed_offset_median_px"] / 2)
    bad = subprocess.run(args + ["--scene", str(scene), "--res-scale", "0"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "--res-scale" in bad.stderr
    # a scene without a ground (a masked capture): the whole mesh, the pixel at the GT box centre
    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "transforms.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "sugar2d_synth"}))
    whole = json.loads(subprocess.run(args + ["--scene", str(plain), "--json", "-"], capture_output=True, text=True).stdout)
    gt = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply"))
    centre = (gt.get_min_bound() + gt.get_max_bound()) / 2
    dist = [np.linalg.norm(np.asarray(fr["transform_matrix"])[:3, 3] - centre) for fr in meta["frames"]]
    assert "ground_samples" not in whole and whole["pixel_size"] == pytest.approx(np.median(dist) / meta["fl_x"], rel=1e-6)
    (plain / "transforms.json").write_text(json.dumps({"frames": []}))
    bad = subprocess.run(args + ["--scene", str(plain)], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "has no frames" in bad.stderr

"""The inward surface bias of 2DGS rendering, on surfels fitted to analytic photos of a sphere.

Surfels start exactly on a textured unit sphere and are fitted to its photos by the photometric
loss alone (benchmarks/diag_surface_bias.py, at a small size). With 2DGS's filter and sort-order
blending they sink into the sphere by a large fraction of a pixel; with the filter off and layered
compositing (stage 1's `surfel_lowpass none` + `layer_tolerance_px`) they stay on it.
"""

import pytest

from tests.helpers import benchmark_script

diag = benchmark_script("diag_surface_bias")

SMALL = ["--width", "40", "--views", "16", "--surfels", "2000", "--steps", "200", "--supersample", "2"]


@pytest.fixture(scope="module")
def fits() -> dict:
    return {
        "paper": diag.run(diag.parser().parse_args(SMALL), "2dgs"),
        "unbiased": diag.run(diag.parser().parse_args(SMALL + ["--layer-px", "3"]), "none"),
    }


def test_paper_rendering_pulls_the_surface_inwards(fits):
    paper = fits["paper"]
    assert paper["surfel_offset_px"] < -0.25
    assert max(paper["median_depth_px"][2:]) < -0.2  # the views within 60° of the normal
    assert paper["silhouette_px"] > 0.3  # 2DGS's filter dilates the silhouette


def test_unfiltered_layered_rendering_keeps_the_surface_in_place(fits):
    unbiased = fits["unbiased"]
    assert abs(unbiased["surfel_offset_px"]) <= 0.15
    assert max(abs(v) for v in unbiased["median_depth_px"]) <= 0.1
    assert abs(unbiased["silhouette_px"]) <= 0.1

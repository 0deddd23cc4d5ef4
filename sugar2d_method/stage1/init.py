"""Prior-guided surfel initialisation (paper §2.1).

SfM points plus `per_image` pixels per training image, drawn from a 2D Gaussian centred on the image:
per axis σ = CENTRE_SIGMA × image size, truncated at the image border (draws outside are redrawn),
which puts exactly 50% of the samples in the central box of half the width and half the height.
Draws on pixels without a valid prior depth (or outside the object mask) are redrawn as well, up to
`MAX_DRAW_ROUNDS` rounds. Samples are back-projected with the (scale-corrected) prior depth, get the
image colour and, with `use_normals`, a rotation whose third axis is the prior normal (tangents
arbitrary but orthonormal). With `use_normals`, SfM points are oriented too (`orient_points`): the
mean of the prior normals of the views that see them (projection on a valid prior pixel whose depth
agrees within `VISIBLE_DEPTH_TOL`), so normal init works with or without depth samples (the paper's
Table 2 adds them one at a time). The total is capped at min(max_points, per_image × N_images): all SfM
points are kept (a random subset if they alone exceed the cap) and the depth samples fill the rest.

A monocular prior is right up to a smooth, view-dependent error (a few % of the depth for real
Metric3D maps, and the per-image scale fit removes only its mean), so each view's samples land off
the surface by that much and the views together seed a layer several % of the depth thick, which a
short run does not collapse (a textured ground comes out bumpy). With `correction="sfm-local"` (not
in the paper) each sample's depth is multiplied by the median z_SfM / d_prior of the `LOCAL_K` SfM
points that project nearest to it in that view (within `LOCAL_RADIUS` × the image width, agreeing
within `LOCAL_AGREE` in log depth, i.e. seen by the view, at least 3 of them); samples with no such
SfM neighbourhood keep the fitted scale, as textureless regions where SfM has no points must.

With `correction="multiview"` (not in the paper) the views check each other, as multi-view stereo
fuses depth maps: a sample of view i is moved along its ray to the depth factor t (a grid over
±`MV_RANGE` in log depth, then a finer one around the best) where the other views' prior depths agree
with it best, under a truncated quadratic cost sum_j min(l_j(t)², `MV_AGREE`²), l_j = log(d_j / z_j)
of the point projected into view j (z_j its depth there, d_j view j's prior depth at that pixel).
A view that sees something in front of the point (occlusion) or behind it (the point floats in its
free space) costs the constant, so it cannot pull the sample. The errors of the views are
independent, so the agreeing views' median replaces the sample's own error. A sample that no other
view confirms within `MV_AGREE` although at least `MV_MIN_OBSERVERS` views see its pixel is dropped:
it lies inside or behind a surface (a depth edge blurred towards the background, a point behind
the object) or in free space; samples seen by fewer views keep their depth.

With `correction="photometric"` (not in the paper) the photos decide, as a plane sweep of multi-view
stereo does: a sample's depth factor t is searched over ±`PH_RANGE` in log depth (`PH_STEPS` grid
points, then as many within one step of the best), and at each t a (2`PH_HALF`+1)² patch around the
sample, on the plane through the moved point with the prior normal (fronto-parallel where the prior
has none), is projected into the `PH_NEIGHBOURS` views nearest in viewing direction; the cost is 1
minus the mean of the best `PH_BEST` normalised cross-correlations (NCC) of the grey patches, so a
neighbour that is occluded there or sees a highlight does not count. A sample moves only where its
own patch has texture (grey std ≥ `PH_MIN_STD`) and the best mean NCC reaches `PH_MIN_NCC` (the
model's `init_sweep_min_ncc`); the rest (textureless surfaces, occlusion in most neighbours) keep
their prior depth, so nothing is dropped.
With `drop_unconfirmed` the textured samples whose best depth the photos still reject (mean NCC below
that threshold although at least one neighbour sees the patch) are dropped instead: most of them lie
where the prior is worst (blurred occlusion edges, behind the object), several % of the depth off,
and only the textureless ones, which no photo can judge, keep the prior.
The prior's error is smooth and a few % of the depth, several pixels of parallax; the photos place a
textured sample to a fraction of a pixel.

With `fill="neighbours"` (not in the paper) the samples the photos do not move (no texture, too few
neighbours, a mean NCC below the threshold; not those `drop_unconfirmed` drops) take the correction
of the moved samples around them instead of keeping the prior's own depth: the median log depth factor
of the `LOCAL_K` moved samples of the same view nearest in the image, within `LOCAL_RADIUS` × the image
width and on the same surface (prior depth within `EDGE_JUMP` in log depth), at least 3 of them, as
the sfm-local correction does with SfM points; samples without such a neighbourhood keep the prior.
The prior's error is smooth, so the moved samples beside a sample measure its error too.

A plane is the surface's tangent only at the sample: on a curved surface the patch's outer pixels lie
behind it (on a convex object), so the best plane sits about <r²>H/2 behind the surface at the sample
(r the patch offsets, H the mean curvature), most of all near the silhouette, where the surface turns
away. With `surface="chord"` (not in the paper) each patch pixel gets its own plane through the
sample, with the mean of the sample's and that pixel's prior normals as normal: on a sphere that is
exactly the chord from the sample to the pixel's surface point, so the patch follows the curvature
the prior normals describe, to second order on any smooth surface. Only the patch pixels on the
sample's own surface (a valid prior depth within `EDGE_JUMP` in log depth of the sample's) take part
in the NCC; a pixel across a depth edge keeps the sample's plane, and a sample with fewer than
`PH_MIN_SUPPORT` of its patch on its surface (at an occlusion edge) is swept with the plane's whole
patch, as without chords. With `surface="auto"` only the samples where the prior normals curve
(`curvature.normal_curvature` at the sample's pixel at least `CHORD_MIN_CURVATURE`) get chords and
the others the plane: on a flat surface the plane is already exact, and the chords there would
only follow the prior normals' noise.

With `weighting="curvature"` (not in the paper) the centred Gaussian's pixel weights are multiplied
by (1 + κ/κ̄)/2, κ the pixel's curvature in the prior normals (`stage1/curvature.py`) and κ̄ its
mean over the view's valid pixels: a pixel of the view's mean curvature gets twice a flat one's
weight, and the sample count is the same. The samples move from flat surfaces (a ground, a wall),
which few large surfels describe, to the curved object, where a denser start measured nearer the
surface (benchmarks/RESULTS.md, surface bias). Drawn with replacement from these weights (the
centred draw repeats pixels too).

With `skip_depth_edges` (not in the paper) no sample is drawn within `EDGE_RADIUS` pixels of a jump in
the prior depth (the window's largest and smallest valid depths differ by more than `EDGE_JUMP` in log
depth; a pixel next to an invalid one counts too). A monocular network blurs its depth across an
occlusion edge, so there the prior lies between the object and what is behind it, often beyond any
correction's range, and those samples seed surfels inside the object and in free space. The window is
the plane sweep's patch: where the prior depth jumps within it, one plane cannot describe the patch.
The threshold is the photometric search range, so a smooth slant (a plane's inverse depth is affine
in the pixel) is kept unless it is that steep, which leaves out only the most grazing ground near
the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np
from scipy.spatial.transform import Rotation
from sklearn.neighbors import NearestNeighbors

from sugar2d_method.data.datamanager import PriorView

from .curvature import curvature_weights, normal_curvature

CENTRE_SIGMA = 0.25602546608510435  # solves (erf(1/(4σ√2)) / erf(1/(2σ√2)))² = 1/2
MAX_DRAW_ROUNDS = 20
VISIBLE_DEPTH_TOL = 0.05  # relative: an SfM point is seen by a view where the prior depth agrees this well
LOCAL_K = 8  # sfm-local correction: SfM neighbours per sample
LOCAL_RADIUS = 0.08  # ... within this fraction of the image width
LOCAL_AGREE = 0.1  # ... that agree with the prior within this |log(z / d)| (seen by the view)
MV_RANGE = 0.15  # multiview correction: the depth factor is searched within exp(±this)
MV_STEPS = 31  # ... on this many grid points, then as many again within one coarse step of the best
MV_AGREE = 0.05  # ... another view agrees where |log(d_j / z_j)| < this (a few % error per prior view)
MV_MIN_OBSERVERS = 3  # ... a sample that no view confirms although this many see its pixel is dropped
PH_RANGE = 0.1  # photometric correction: the depth factor is searched within exp(±this)
PH_STEPS = 41  # ... on this many grid points, then as many again within one coarse step of the best
PH_HALF = 3  # ... patch half-size in pixels (7×7)
PH_NEIGHBOURS = 6  # ... views nearest in viewing direction (within PH_MAX_ANGLE_DEG) that are compared
PH_MAX_ANGLE_DEG = 60.0  # ... the largest angle between the two views' optical axes
PH_BEST = 3  # ... the best this many NCCs are averaged (occlusion, highlights)
PH_MIN_NCC = 0.5  # ... a sample moves only where that mean reaches this
PH_MIN_STD = 0.02  # ... and its own patch's grey std reaches this (texture; images in [0, 1])
PH_MIN_SUPPORT = 0.5  # surface "chord": the chords where this share of the patch lies on the sample's surface
CHORD_MIN_CURVATURE = 0.02  # surface "auto": chords where the prior normals turn by this much per pixel (rad/px; a curvature radius of about 70 px); the path-traced scenes' objects read 0.054-0.059 at the median, their ground 0.004-0.005
PH_CHUNK = 256  # samples per batch (memory)
EDGE_RADIUS = PH_HALF  # skip_depth_edges: half-size in pixels of the window around a sample
EDGE_JUMP = PH_RANGE  # ... a jump is a log-depth range within the window above this


@dataclass
class InitPoints:
    """Initial surfels before activation."""

    means: np.ndarray  # [N,3]
    colors: np.ndarray  # [N,3] in [0,1]
    normals: Optional[np.ndarray]  # [N,3] world normals, NaN rows = no orientation (random rotation)


def sample_centre_pixels(width: int, height: int, n: int, valid: Optional[np.ndarray],
                         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Up to `n` pixel indices (rows, cols) from the truncated centred 2D Gaussian, on `valid` pixels."""
    rows, cols = [], []
    need = n
    for _ in range(MAX_DRAW_ROUNDS):
        if need <= 0:
            break
        draw = max(2 * need, 64)
        x = rng.normal(width / 2.0, CENTRE_SIGMA * width, draw)
        y = rng.normal(height / 2.0, CENTRE_SIGMA * height, draw)
        inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
        c, r = x[inside].astype(np.int64), y[inside].astype(np.int64)
        if valid is not None:
            keep = valid[r, c]
            r, c = r[keep], c[keep]
        rows.append(r[:need])
        cols.append(c[:need])
        need -= len(rows[-1])
    return np.concatenate(rows), np.concatenate(cols)


def sample_curvature_pixels(width: int, height: int, n: int, valid: np.ndarray, curvature: np.ndarray,
                            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`n` pixel indices (rows, cols) on `valid` pixels, weighted by the centred Gaussian × (1 + κ/κ̄)/2."""
    cols, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    weight = np.exp(-0.5 * (((cols - width / 2.0) / (CENTRE_SIGMA * width)) ** 2
                            + ((rows - height / 2.0) / (CENTRE_SIGMA * height)) ** 2)) * valid
    weight = weight * curvature_weights(curvature, valid)
    if not weight.sum() > 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    idx = rng.choice(weight.size, n, p=(weight / weight.sum()).ravel())
    return idx // width, idx % width


def depth_edges(depth: np.ndarray) -> np.ndarray:
    """[H,W] True where the valid (> 0) prior depth within `EDGE_RADIUS` pixels spans more than
    `EDGE_JUMP` in log depth, or an invalid pixel lies that near (see the module docstring)."""
    from scipy.ndimage import maximum_filter, minimum_filter
    valid = depth > 0
    log_depth = np.log(np.where(valid, depth, 1.0))
    size = 2 * EDGE_RADIUS + 1
    high = maximum_filter(np.where(valid, log_depth, -np.inf), size=size, mode="nearest")
    low = minimum_filter(np.where(valid, log_depth, np.inf), size=size, mode="nearest")
    near_invalid = minimum_filter(valid.astype(np.uint8), size=size, mode="nearest") == 0
    return near_invalid | (high - low > EDGE_JUMP)


def backproject(view: PriorView, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points and world normals of the given pixels of `view` (pixel centres at +0.5)."""
    depth = view.depth[rows, cols]
    pix = np.stack([cols + 0.5, rows + 0.5, np.ones_like(depth)], axis=-1)
    cam = (pix @ np.linalg.inv(view.K).T) * depth[:, None]
    world = cam @ view.c2w[:3, :3].T + view.c2w[:3, 3]
    normals = view.normal[rows, cols].astype(np.float64) @ view.c2w[:3, :3].T
    return world, normals


def local_correction(view: PriorView, sfm_xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Per-sample depth factor [n] of the sfm-local correction (see the module docstring); 1 where a
    sample has fewer than 3 agreeing SfM neighbours."""
    h, w = view.depth.shape
    w2c = np.linalg.inv(view.c2w)
    cam = sfm_xyz @ w2c[:3, :3].T + w2c[:3, 3]
    cam = cam[cam[:, 2] > 1e-6]
    pix = cam @ view.K.T
    u, v = pix[:, 0] / pix[:, 2], pix[:, 1] / pix[:, 2]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v, z = u[inside], v[inside], cam[inside, 2]
    d = view.depth[v.astype(np.int64), u.astype(np.int64)]
    ok = d > 0
    log_ratio = np.log(z[ok] / d[ok])
    agree = np.abs(log_ratio) < LOCAL_AGREE
    return local_median_factor(np.stack([u[ok][agree], v[ok][agree]], 1), log_ratio[agree],
                               np.stack([cols + 0.5, rows + 0.5], 1), LOCAL_RADIUS * w)


def local_median_factor(anchor_pix: np.ndarray, anchor_log: np.ndarray, query_pix: np.ndarray, radius: float,
                        agrees: Optional[Callable[[np.ndarray], np.ndarray]] = None) -> np.ndarray:
    """Per query pixel [n]: exp of the median `anchor_log` of the `LOCAL_K` anchors nearest it in the
    image within `radius` pixels (and where `agrees(idx)` [n,k] holds), at least 3 of them; 1 where
    fewer are."""
    from scipy.spatial import cKDTree

    out = np.ones(len(query_pix))
    if len(anchor_pix) < 3:
        return out
    k = min(LOCAL_K, len(anchor_pix))
    dist, idx = cKDTree(anchor_pix).query(query_pix, k=k)
    use = dist <= radius
    if agrees is not None:
        use &= agrees(idx)
    near = np.where(use, anchor_log[idx], np.nan)
    enough = np.isfinite(near).sum(1) >= 3
    if enough.any():
        out[enough] = np.exp(np.nanmedian(near[enough], axis=1))
    return out


def _log_ratios(view: PriorView, points: np.ndarray) -> np.ndarray:
    """log(d / z) [...] of world points [...,3] in `view` (z their depth, d the prior depth at their
    pixel); NaN where a point is behind the camera, outside the image or on a pixel without prior."""
    h, w = view.depth.shape
    w2c = np.linalg.inv(view.c2w)
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    z = cam[..., 2]
    out = np.full(z.shape, np.nan)
    front = z > 1e-9
    pix = cam[front] @ view.K.T
    u, v = pix[:, 0] / pix[:, 2], pix[:, 1] / pix[:, 2]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d = np.zeros(len(u))
    d[inside] = view.depth[v[inside].astype(np.int64), u[inside].astype(np.int64)]
    ok = d > 0
    vals = np.full(len(u), np.nan)
    vals[ok] = np.log(d[ok] / z[front][ok])
    out[front] = vals
    return out


def multiview_correction(views: Sequence[PriorView], index: int, points: np.ndarray) -> np.ndarray:
    """Per-sample depth factor [n] of the multiview correction of view `index`'s samples, back-projected
    to world `points` [n,3] (see the module docstring); NaN = drop the sample."""
    n = len(points)
    centre = views[index].c2w[:3, 3]
    others = [v for j, v in enumerate(views) if j != index]
    observers = np.zeros(n, dtype=np.int64)
    for other in others:
        observers += np.isfinite(_log_ratios(other, points))

    def cost(log_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Truncated costs [n,G] and agreeing views [n,G] of the samples moved by exp(log_t) [n,G]."""
        moved = centre + (points - centre)[:, None, :] * np.exp(log_t)[..., None]
        total, agree = np.zeros(log_t.shape), np.zeros(log_t.shape, dtype=np.int64)
        for other in others:
            lr = _log_ratios(other, moved)
            good = np.abs(lr) < MV_AGREE  # NaN compares False
            total += np.where(good, lr * lr, MV_AGREE**2)
            agree += good
        return total, agree

    coarse = np.linspace(-MV_RANGE, MV_RANGE, MV_STEPS)
    step = coarse[1] - coarse[0]
    c_cost, _ = cost(np.broadcast_to(coarse, (n, MV_STEPS)))
    best = coarse[c_cost.argmin(1)]
    fine = best[:, None] + np.linspace(-step, step, MV_STEPS)[None, :]
    f_cost, f_agree = cost(fine)
    pick = f_cost.argmin(1)
    factor = np.exp(fine[np.arange(n), pick])
    confirmed = f_agree[np.arange(n), pick] > 0
    factor[~confirmed & (observers >= MV_MIN_OBSERVERS)] = np.nan
    factor[~confirmed & (observers < MV_MIN_OBSERVERS)] = 1.0
    return factor


def nearest_views(c2ws: Sequence[np.ndarray], index: int, count: int = PH_NEIGHBOURS,
                  max_angle_deg: float = PH_MAX_ANGLE_DEG) -> list[int]:
    """Indices of up to `count` other cameras (c2w [4,4], OpenCV axes) nearest to camera `index` in
    optical-axis angle, within `max_angle_deg` and not at the same place."""
    axis = c2ws[index][:3, 2]
    centre = c2ws[index][:3, 3]
    scored = []
    for j, other in enumerate(c2ws):
        if j == index or np.linalg.norm(other[:3, 3] - centre) < 1e-9:
            continue
        angle = np.degrees(np.arccos(np.clip(axis @ other[:3, 2], -1.0, 1.0)))
        if angle <= max_angle_deg:
            scored.append((angle, j))
    return [j for _, j in sorted(scored)[:count]]


def _grey(view: PriorView):
    import torch

    return torch.from_numpy(np.ascontiguousarray(view.image, dtype=np.float32).mean(-1))[None, None]


def photometric_correction(views: Sequence[PriorView], index: int, rows: np.ndarray, cols: np.ndarray,
                           surface: str = "plane", drop_unconfirmed: bool = False,
                           min_ncc: float = PH_MIN_NCC, fill: str = "prior") -> np.ndarray:
    """Per-sample depth factor [n] of the photometric correction of view `index`'s samples at pixels
    (rows, cols) (see the module docstring); where the photos do not decide (mean NCC below `min_ncc`)
    1 (`fill` "prior") or the moved neighbours' correction (`fill` "neighbours"), NaN (drop) where
    `drop_unconfirmed` and the photos reject a textured sample."""
    if fill not in ("prior", "neighbours"):
        raise ValueError(f"init_sweep_fill: expected 'prior' or 'neighbours', got {fill!r}")
    factor, score = photometric_search(views, index, rows, cols, surface)
    moved = score >= min_ncc
    out = np.where(moved, factor, 1.0)
    if fill == "neighbours":
        out[~moved] = neighbour_correction(views[index].depth, rows, cols, moved, factor)[~moved]
    if drop_unconfirmed:
        out[(score > -1.0) & ~moved] = np.nan
    return out


def neighbour_correction(depth: np.ndarray, rows: np.ndarray, cols: np.ndarray, anchors: np.ndarray,
                         factor: np.ndarray) -> np.ndarray:
    """Per-sample depth factor [n] from the `anchors` [n] (bool) samples' `factor`s around it: the median
    log factor of the `LOCAL_K` nearest anchors in the image within `LOCAL_RADIUS` × the width whose prior
    `depth` lies within `EDGE_JUMP` in log depth of the sample's, at least 3; 1 where fewer are."""
    pix = np.stack([cols + 0.5, rows + 0.5], 1).astype(np.float64)
    d = depth[rows, cols].astype(np.float64)
    d_anchor = d[anchors]

    def same_surface(idx: np.ndarray) -> np.ndarray:
        return (d[:, None] > 0) & (np.abs(np.log(np.maximum(d_anchor[idx], 1e-12) / np.maximum(d[:, None], 1e-12))) <= EDGE_JUMP)

    return local_median_factor(pix[anchors], np.log(factor[anchors]), pix, LOCAL_RADIUS * depth.shape[1], same_surface)


def photometric_search(views: Sequence[PriorView], index: int, rows: np.ndarray,
                       cols: np.ndarray, surface: str = "plane") -> tuple[np.ndarray, np.ndarray]:
    """The plane sweep of the photometric correction: per sample the best depth factor [n] and its
    mean NCC of the best `PH_BEST` neighbours [n] (-1 where the patch has no texture or too few
    neighbours exist); `surface` "plane", "chord" or "auto" (see the module docstring)."""
    if surface not in ("plane", "chord", "auto"):
        raise ValueError(f"init_sweep_surface: expected 'plane', 'chord' or 'auto', got {surface!r}")
    import torch
    import torch.nn.functional as F

    view = views[index]
    n = len(rows)
    factor, score = np.ones(n), np.full(n, -1.0)
    neighbours = nearest_views([v.c2w for v in views], index)
    if len(neighbours) < PH_BEST or n == 0:
        return factor, score
    h, w = view.depth.shape
    offsets = np.arange(-PH_HALF, PH_HALF + 1)
    dv, du = [a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij")]  # [P]
    ref_grey = _grey(view)[0, 0].numpy()
    pr = np.clip(rows[:, None] + dv[None], 0, h - 1)
    pc = np.clip(cols[:, None] + du[None], 0, w - 1)
    depth0 = view.depth[rows, cols].astype(np.float64)[:, None]  # [n,1]
    own = np.ones((n, len(dv)), dtype=bool)  # the patch pixels on the sample's own surface
    curved = np.full(n, surface == "chord")  # [n] the samples that may get chords
    if surface == "auto":
        curved = normal_curvature(view.normal, np.linalg.norm(view.normal, axis=-1) > 0.5)[rows, cols] >= CHORD_MIN_CURVATURE
    if curved.any():  # a valid prior depth without a jump; the plane's whole patch where too few are
        prior = view.depth[pr, pc].astype(np.float64)  # [n,P]
        own = (prior > 0) & (np.abs(np.log(np.maximum(prior, 1e-12) / depth0)) <= EDGE_JUMP)
    chords = curved & (own.mean(1) >= PH_MIN_SUPPORT)  # [n]
    weight = np.where(chords[:, None], own, True).astype(np.float64)
    support = weight.sum(1)  # [n] >= 1 (the sample's own pixel)
    ref = ref_grey[pr, pc].astype(np.float64)  # [n,P]
    ref = (ref - (ref * weight).sum(1, keepdims=True) / support[:, None]) * weight
    ref_std = np.sqrt((ref**2).sum(1) / support)
    textured = ref_std >= PH_MIN_STD
    # patch points at depth factor 1 (camera frame), B [n,P,3]: on the plane through the sample with its
    # prior normal ("plane"), or per pixel on the plane whose normal is the mean of its own and the
    # sample's prior normals ("chord")
    Kinv = np.linalg.inv(view.K)
    rays = np.stack([pc + 0.5, pr + 0.5, np.ones_like(pc, dtype=np.float64)], -1) @ Kinv.T  # [n,P,3]
    ray0 = np.stack([cols + 0.5, rows + 0.5, np.ones(n)], -1) @ Kinv.T  # [n,3]
    nrm = view.normal[rows, cols].astype(np.float64)
    has_normal = np.linalg.norm(nrm, axis=1) > 0.5
    nrm = np.where(has_normal[:, None], nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12),
                   np.array([0.0, 0.0, -1.0]))
    plane = np.broadcast_to(nrm[:, None, :], rays.shape)
    if chords.any():
        pix_nrm = view.normal[pr, pc].astype(np.float64)  # [n,P,3]
        length = np.linalg.norm(pix_nrm, axis=-1, keepdims=True)
        use = (chords[:, None] & own)[..., None] & (length > 0.5) & has_normal[:, None, None]
        chord = plane + pix_nrm / np.maximum(length, 1e-12)
        chord /= np.maximum(np.linalg.norm(chord, axis=-1, keepdims=True), 1e-12)
        plane = np.where(use, chord, plane)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (plane * ray0[:, None, :]).sum(-1) / (plane * rays).sum(-1)
    rho = np.where(np.isfinite(rho), np.clip(rho, 0.5, 2.0), 1.0)  # grazing planes: clamp the slant
    base = rays * (depth0 * rho)[..., None]
    greys = [_grey(views[j]) for j in neighbours]
    maps = []  # per neighbour: M [3,3], b [3] with pixel_homogeneous = t · M B + b
    for j in neighbours:
        other = views[j]
        w2c = np.linalg.inv(other.c2w)
        maps.append((other.K @ w2c[:3, :3] @ view.c2w[:3, :3], other.K @ (w2c[:3, :3] @ view.c2w[:3, 3] + w2c[:3, 3]),
                     other.depth.shape))
    ref_t = torch.from_numpy(ref / np.maximum(ref_std, 1e-12)[:, None]).float()  # [n,P] unit weighted variance, 0 off the weights
    weight_t = torch.from_numpy(weight)

    def mean_ncc(sel: np.ndarray, log_t: np.ndarray) -> np.ndarray:
        """Mean of the best PH_BEST NCCs [s,G] of samples `sel` at depth factors exp(log_t) [s,G]."""
        t = torch.from_numpy(np.exp(log_t)).float()[:, :, None, None]  # [s,G,1,1]
        ref_sel = ref_t[sel][:, None].double()  # [s,1,P]
        w_sel = weight_t[sel][:, None]  # [s,1,P]
        w_sum = w_sel.sum(-1)  # [s,1]
        scores = []
        for (M, b, (hj, wj)), grey in zip(maps, greys):
            mb = torch.from_numpy(base[sel] @ M.T).float()[:, None]  # [s,1,P,3]
            hom = t * mb + torch.from_numpy(b).float()
            z = hom[..., 2]
            u, v = hom[..., 0] / z.clamp_min(1e-9), hom[..., 1] / z.clamp_min(1e-9)
            grid = torch.stack([2 * u / wj - 1, 2 * v / hj - 1], -1).reshape(1, -1, 1, 2)
            vals = F.grid_sample(grey, grid, mode="bilinear", padding_mode="border", align_corners=False)
            vals = vals.reshape(z.shape).double()  # [s,G,P]
            vals = (vals - (vals * w_sel).sum(-1, keepdim=True) / w_sum[..., None]) * w_sel
            std = (vals.pow(2).sum(-1) / w_sum).sqrt()
            ncc = (vals * ref_sel).sum(-1) / w_sum / std.clamp_min(1e-6)
            centre = hom[..., PH_HALF * (2 * PH_HALF + 1) + PH_HALF, :]
            cu, cv = centre[..., 0] / centre[..., 2].clamp_min(1e-9), centre[..., 1] / centre[..., 2].clamp_min(1e-9)
            inside = (centre[..., 2] > 1e-9) & (cu >= 0) & (cu < wj) & (cv >= 0) & (cv < hj) & (std > 1e-6)
            scores.append(torch.where(inside, ncc, torch.full_like(ncc, -1.0)))
        best = torch.stack(scores, -1).topk(PH_BEST, dim=-1).values.mean(-1)
        return best.numpy()

    coarse = np.linspace(-PH_RANGE, PH_RANGE, PH_STEPS)
    step = coarse[1] - coarse[0]
    todo = np.nonzero(textured)[0]
    for start in range(0, len(todo), PH_CHUNK):
        sel = todo[start:start + PH_CHUNK]
        c_score = mean_ncc(sel, np.broadcast_to(coarse, (len(sel), PH_STEPS)))
        best = coarse[c_score.argmax(1)]
        fine = best[:, None] + np.linspace(-step, step, PH_STEPS)[None, :]
        f_score = mean_ncc(sel, fine)
        pick = f_score.argmax(1)
        factor[sel] = np.exp(fine[np.arange(len(sel)), pick])
        score[sel] = f_score[np.arange(len(sel)), pick]
    return factor, score


def orient_points(points: np.ndarray, views: Sequence[PriorView]) -> np.ndarray:
    """World normals [N,3] of points from the prior normals of the views that see them (mean of the
    unit normals, camera-facing in each view); NaN rows where no view sees a point."""
    total = np.zeros((len(points), 3))
    for view in views:
        h, w = view.depth.shape
        w2c = np.linalg.inv(view.c2w)
        cam = points @ w2c[:3, :3].T + w2c[:3, 3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            pix = cam @ view.K.T
            u, v = pix[:, 0] / pix[:, 2], pix[:, 1] / pix[:, 2]
        ok = (z > 0) & np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        idx = np.nonzero(ok)[0]
        c, r = u[idx].astype(np.int64), v[idx].astype(np.int64)
        d = view.depth[r, c]
        seen = (d > 0) & (np.abs(d - z[idx]) <= VISIBLE_DEPTH_TOL * z[idx])
        if view.mask is not None:
            seen &= view.mask[r, c]
        idx, r, c = idx[seen], r[seen], c[seen]
        n = view.normal[r, c].astype(np.float64)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        good = norm[:, 0] > 0.5
        total[idx[good]] += (n[good] / norm[good]) @ view.c2w[:3, :3].T
    length = np.linalg.norm(total, axis=1, keepdims=True)
    return np.where(length > 1e-6, total / np.maximum(length, 1e-12), np.nan)


def prior_init(views: Sequence[PriorView], sfm_xyz: np.ndarray, sfm_rgb: np.ndarray, per_image: int,
               max_points: int, use_depth: bool, use_normals: bool, seed: int = 0,
               correction: str = "none", skip_depth_edges: bool = False,
               drop_unconfirmed: bool = False, sweep_surface: str = "plane",
               weighting: str = "centre", sweep_min_ncc: float = PH_MIN_NCC,
               sweep_fill: str = "prior") -> InitPoints:
    """The paper's initial point set (SfM + depth-prior samples), see the module docstring;
    `correction` "none" (paper), "sfm-local", "multiview" or "photometric" (its patch on `sweep_surface`
    "plane" or "chord", a sample moving where its mean NCC reaches `sweep_min_ncc`, the others keeping
    the prior depth or taking their moved neighbours' correction, `sweep_fill` "prior" or "neighbours";
    with `drop_unconfirmed`, the textured samples the photos reject are dropped);
    `skip_depth_edges` draws no sample near a jump of the prior depth; `weighting` "centre" (paper)
    or "curvature" (the centred weights times the prior normals' curvature term)."""
    if correction not in ("none", "sfm-local", "multiview", "photometric"):
        raise ValueError("init_depth_correction: expected 'none', 'sfm-local', 'multiview' or 'photometric', "
                         f"got {correction!r}")
    if not 0.0 < sweep_min_ncc <= 1.0:
        raise ValueError(f"init_sweep_min_ncc: expected a mean NCC in (0, 1], got {sweep_min_ncc}")
    if weighting not in ("centre", "curvature"):
        raise ValueError(f"init_sample_weighting: expected 'centre' or 'curvature', got {weighting!r}")
    rng = np.random.default_rng(seed)
    sfm_xyz = np.asarray(sfm_xyz, dtype=np.float64).reshape(-1, 3)
    sfm_rgb = np.asarray(sfm_rgb, dtype=np.float64).reshape(-1, 3)
    if not views:
        return InitPoints(sfm_xyz, sfm_rgb, None)
    if not use_depth:
        return InitPoints(sfm_xyz, sfm_rgb, orient_points(sfm_xyz, views) if use_normals else None)
    cap = min(max_points, per_image * len(views))
    xyz, rgb, nrm = [], [], []
    for index, view in enumerate(views):
        h, w = view.depth.shape
        valid = view.depth > 0
        if skip_depth_edges:
            valid &= ~depth_edges(view.depth)
        if view.mask is not None:
            valid &= view.mask
        if weighting == "curvature":
            curvature = normal_curvature(view.normal, valid & (np.linalg.norm(view.normal, axis=-1) > 0.5))
            r, c = sample_curvature_pixels(w, h, per_image, valid, curvature, rng)
        else:
            r, c = sample_centre_pixels(w, h, per_image, valid, rng)
        p, n = backproject(view, r, c)
        factor = None
        if correction == "sfm-local" and len(sfm_xyz):
            factor = local_correction(view, sfm_xyz, r, c)
        elif correction == "multiview" and len(views) > 1:
            factor = multiview_correction(views, index, p)
        elif correction == "photometric" and len(views) > 1:
            factor = photometric_correction(views, index, r, c, sweep_surface, drop_unconfirmed, sweep_min_ncc,
                                            sweep_fill)
        if factor is not None:
            keep = np.isfinite(factor)
            r, c, p, n, factor = r[keep], c[keep], p[keep], n[keep], factor[keep]
            centre = view.c2w[:3, 3]
            p = centre + (p - centre) * factor[:, None]
        xyz.append(p)
        nrm.append(n)
        rgb.append(view.image[r, c].astype(np.float64))
    xyz, rgb, nrm = np.concatenate(xyz), np.concatenate(rgb), np.concatenate(nrm)
    if len(sfm_xyz) >= cap:
        keep = rng.choice(len(sfm_xyz), cap, replace=False)
        return InitPoints(sfm_xyz[keep], sfm_rgb[keep], orient_points(sfm_xyz[keep], views) if use_normals else None)
    room = cap - len(sfm_xyz)
    if len(xyz) > room:
        keep = rng.choice(len(xyz), room, replace=False)
        xyz, rgb, nrm = xyz[keep], rgb[keep], nrm[keep]
    norm = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.where(norm > 0.5, nrm / np.maximum(norm, 1e-12), np.nan)
    normals = np.concatenate([orient_points(sfm_xyz, views), nrm]) if use_normals else None
    return InitPoints(np.concatenate([sfm_xyz, xyz]), np.concatenate([sfm_rgb, rgb]), normals)


def quats_from_normals(normals: np.ndarray) -> np.ndarray:
    """Unit quaternions (w,x,y,z) of rotations whose third column is `normals` [N,3] (unit)."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(helper, n)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return rotmat_to_quat(np.stack([t1, t2, n], axis=2))


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (w,x,y,z), w >= 0, of rotation matrices [N,3,3]."""
    q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]  # scipy is scalar-last
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def knn_scales(means: np.ndarray) -> np.ndarray:
    """2DGS initial scale: sqrt of the mean squared distance to the 3 nearest neighbours (≥ 1e-7²)."""
    k = min(4, len(means))
    dist, _ = NearestNeighbors(n_neighbors=k).fit(means).kneighbors(means)
    d2 = np.mean(dist[:, 1:] ** 2, axis=1) if k > 1 else np.ones(len(means))
    return np.sqrt(np.maximum(d2, 1e-7))

"""Tile binning: which splats touch which screen tile, depth-sorted per tile, grouped in chunks.

Mirrors the CUDA structure (duplicate each splat per touched tile, sort by (tile, depth), tile
ranges); the reference then evaluates whole chunks of tiles as dense [tiles, L, pixels] blocks so
that time and memory scale with the touched splat-pixel pairs, not with N x H x W.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import torch
from torch import Tensor

from .common import pixel_range


@dataclass
class TileBins:
    """Splat ids sorted by (tile, depth) with per-tile ranges."""

    tile_size: int
    tiles_x: int
    tiles_y: int
    sorted_splats: Tensor  # [P] splat id of each (tile, splat) pair, sorted by tile then depth
    tile_start: Tensor  # [tiles] first pair of each tile
    tile_count: Tensor  # [tiles] number of splats in each tile
    on_screen: Tensor  # [N] bool: the splat touches at least one pixel


def bin_splats(box: Tensor, visible: Tensor, depth: Tensor, width: int, height: int, tile_size: int) -> TileBins:
    """Assign each visible splat to every tile its screen box [N,4] (xmin, xmax, ymin, ymax) touches."""
    device = box.device
    tiles_x = (width + tile_size - 1) // tile_size
    tiles_y = (height + tile_size - 1) // tile_size
    col0, col1 = pixel_range(box[:, 0], box[:, 1], width)
    row0, row1 = pixel_range(box[:, 2], box[:, 3], height)
    visible = visible & (col0 <= col1) & (row0 <= row1)
    ids = torch.nonzero(visible).squeeze(1)
    tx0, tx1 = col0[ids] // tile_size, col1[ids] // tile_size
    ty0, ty1 = row0[ids] // tile_size, row1[ids] // tile_size
    nx, ny = tx1 - tx0 + 1, ty1 - ty0 + 1
    counts = nx * ny
    pair_splat = torch.repeat_interleave(torch.arange(ids.numel(), device=device), counts)
    first_pair = torch.cumsum(counts, 0) - counts
    local = torch.arange(pair_splat.numel(), device=device) - first_pair[pair_splat]
    tile_x = tx0[pair_splat] + local % nx[pair_splat]
    tile_y = ty0[pair_splat] + local // nx[pair_splat]
    tile_id = tile_y * tiles_x + tile_x

    depth_rank = torch.empty_like(ids)
    depth_rank[torch.argsort(depth[ids], stable=True)] = torch.arange(ids.numel(), device=device)
    key = tile_id * max(ids.numel(), 1) + depth_rank[pair_splat]
    order = torch.argsort(key)
    n_tiles = tiles_x * tiles_y
    tile_count = torch.bincount(tile_id, minlength=n_tiles)
    tile_start = torch.cumsum(tile_count, 0) - tile_count
    return TileBins(tile_size, tiles_x, tiles_y, ids[pair_splat[order]], tile_start, tile_count, visible)


def tile_chunks(bins: TileBins, pad_index: int, pair_budget: int) -> Iterator[tuple[Tensor, Tensor]]:
    """Yield (tile ids [T], splat index lists [T, L] padded with `pad_index`) for the non-empty
    tiles, grouped by similar list length so that T * L * pixels_per_tile stays near `pair_budget`."""
    pixels = bins.tile_size * bins.tile_size
    tiles = torch.nonzero(bins.tile_count > 0).squeeze(1)
    if tiles.numel() == 0:
        return
    counts = bins.tile_count[tiles]
    by_len = torch.argsort(counts)
    tiles, counts = tiles[by_len], counts[by_len]
    counts_list = counts.tolist()
    begin = 0
    n = len(counts_list)
    while begin < n:
        end = begin + 1
        while end < n and (end + 1 - begin) * counts_list[end] * pixels <= pair_budget:
            end += 1
        chunk_tiles = tiles[begin:end]
        longest = counts_list[end - 1]
        slots = torch.arange(longest, device=tiles.device)
        starts = bins.tile_start[chunk_tiles]
        valid = slots[None, :] < counts[begin:end, None]
        pos = (starts[:, None] + slots[None, :]).clamp(max=bins.sorted_splats.numel() - 1)
        lists = torch.where(valid, bins.sorted_splats[pos], torch.full_like(pos, pad_index))
        yield chunk_tiles, lists
        begin = end

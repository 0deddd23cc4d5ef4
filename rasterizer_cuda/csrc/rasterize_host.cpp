// Host build of the tile rasterizer: the same binning and per-pixel math as the CUDA kernels
// (rasterize_math.h), with loops in place of thread blocks. CPU tests compare it against the PyTorch
// reference, so they exercise exactly the math the kernels run.
#include <torch/extension.h>

#include <algorithm>
#include <limits>
#include <numeric>
#include <vector>

#include "preprocess_ops.h"
#include "rasterize_math.h"

using namespace r2d;

namespace {

struct Bins {
    torch::Tensor sorted_ids;  // [P] int32
    torch::Tensor ranges;      // [tiles, 2] int32: [start, end) of each tile in sorted_ids
    torch::Tensor on_screen;   // [N] bool
    int tiles_x, tiles_y, tile_size;
};

// binning.bin_splats: duplicate each visible splat per touched tile, sort by (tile, depth).
Bins bin_splats(const torch::Tensor& box, const torch::Tensor& visible, const torch::Tensor& depth, int width,
                int height, int tile_size) {
    const int64_t n = box.size(0);
    const int tiles_x = (width + tile_size - 1) / tile_size, tiles_y = (height + tile_size - 1) / tile_size;
    auto box_c = box.contiguous();
    auto vis = visible.contiguous();
    auto z = depth.to(torch::kFloat32).contiguous();
    const double* b = box_c.data_ptr<double>();
    const bool* v = vis.data_ptr<bool>();
    const float* zp = z.data_ptr<float>();
    std::vector<uint64_t> keys;
    std::vector<int32_t> ids;
    auto on_screen = torch::zeros({n}, torch::kBool);
    bool* on = on_screen.data_ptr<bool>();
    for (int64_t i = 0; i < n; ++i) {
        int rect[4];
        if (tile_rect(b + 4 * i, v[i], width, height, tile_size, rect) == 0) continue;
        on[i] = true;
        for (int ty = rect[2]; ty <= rect[3]; ++ty)
            for (int tx = rect[0]; tx <= rect[1]; ++tx) {
                keys.push_back(pair_key(ty * tiles_x + tx, zp[i]));
                ids.push_back(int32_t(i));
            }
    }
    std::vector<int64_t> order(keys.size());
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int64_t a, int64_t c) { return keys[a] < keys[c]; });
    const int64_t p = int64_t(keys.size());
    auto sorted = torch::empty({p}, torch::kInt32);
    auto ranges = torch::zeros({int64_t(tiles_x) * tiles_y, 2}, torch::kInt32);
    int32_t* s = sorted.data_ptr<int32_t>();
    int32_t* r = ranges.data_ptr<int32_t>();
    for (int64_t k = 0; k < p; ++k) {
        s[k] = ids[order[k]];
        const int tile = int(keys[order[k]] >> 32);
        if (k == 0 || int(keys[order[k - 1]] >> 32) != tile) r[2 * tile] = int32_t(k);
        if (k == p - 1 || int(keys[order[k + 1]] >> 32) != tile) r[2 * tile + 1] = int32_t(k + 1);
    }
    return {sorted, ranges, on_screen, tiles_x, tiles_y, tile_size};
}

// One (splat, pixel) evaluation: offset, rho, depth and alpha of splat i at pixel centre (pix_x, pix_y).
template <typename T> struct Pair {
    T dx, dy, rho, z, raw, alpha;
    bool use3d, clamped;
};

template <Kind K, typename T>
Pair<T> eval_pair(const T* center, const T* opacity, const T* params, int q, int32_t i, T pix_x, T pix_y, T near) {
    Pair<T> p;
    p.dx = pix_x - center[2 * i];
    p.dy = pix_y - center[2 * i + 1];
    rho_depth<K>(params + int64_t(q) * i, p.dx, p.dy, p.rho, p.z, p.use3d);
    p.alpha = splat_alpha(p.rho, p.z, opacity[i], opacity_cutoff_sq(opacity[i]), near, p.raw, p.clamped);
    return p;
}

// One tile of the image: its pixel origin, size (clipped to the image) and side `ts`; pixel k of the
// tile is (x0 + k % ts, y0 + k / ts).
struct Tile {
    int64_t index;
    int x0, y0, w, h, ts;
};

// Calls fn(tile) for every tile of the image, tiles in parallel (the CPU's stand-in for one thread
// block per tile). Within a tile the host loops splat by splat, each over the tile's pixels its box
// covers, where a kernel's thread loops over the splats of its one pixel: each pixel still sees its
// splats in list order, and a splat's parameters are read once per tile, not once per pixel.
template <typename Fn> void for_each_tile(int tiles_x, int tiles_y, int ts, int width, int height, const Fn& fn) {
    at::parallel_for(0, int64_t(tiles_x) * tiles_y, 1, [&](int64_t t0, int64_t t1) {
        for (int64_t t = t0; t < t1; ++t) {
            const int x0 = int(t % tiles_x) * ts, y0 = int(t / tiles_x) * ts;
            fn(Tile{t, x0, y0, std::min(ts, width - x0), std::min(ts, height - y0), ts});
        }
    });
}

// Calls fn(k, pix) for every pixel of `tile`: k its index in the tile, pix in the image.
template <typename Fn> inline void for_tile_pixels(const Tile& tile, int width, const Fn& fn) {
    for (int y = tile.y0; y < tile.y0 + tile.h; ++y)
        for (int x = tile.x0; x < tile.x0 + tile.w; ++x) fn((y - tile.y0) * tile.ts + (x - tile.x0), int64_t(y) * width + x);
}

// Calls fn(k, x, y) for the pixels of `tile` whose centres lie in splat i's screen box (binning's
// box: the ellipse at the opacity cutoff and the filter disk, padded), outside which `eval_pair`
// gives alpha 0, which changes no state of the compositing or of its backward. The host's own
// saving: the kernels, like gsplat's, evaluate every pair of a tile.
template <typename Fn> inline void for_box_pixels(const double* box, int32_t i, const Tile& tile, int width,
                                                  int height, const Fn& fn) {
    const double* b = box + 4 * int64_t(i);
    int c0, c1, r0, r1;
    pixel_range(b[0], b[1], width, c0, c1);
    pixel_range(b[2], b[3], height, r0, r1);
    c0 = std::max(c0, tile.x0);
    c1 = std::min(c1, tile.x0 + tile.w - 1);
    r0 = std::max(r0, tile.y0);
    r1 = std::min(r1, tile.y0 + tile.h - 1);
    for (int y = r0; y <= r1; ++y)
        for (int x = c0; x <= c1; ++x) fn((y - tile.y0) * tile.ts + (x - tile.x0), x, y);
}

// Per-thread gradient rows [center 2, opacity, params q, feats nf, planes 9 if wanted] per splat:
// the CPU's stand-in for the kernels' atomics, summed into the outputs at the end.
template <typename T> struct GradBuffers {
    int64_t n;
    int q, nf, stride;
    bool planes;
    std::vector<std::vector<T>> rows;

    GradBuffers(int64_t n_, int q_, int nf_, bool planes_)
        : n(n_), q(q_), nf(nf_), stride(3 + q_ + nf_ + (planes_ ? PLANE_PARAMS : 0)), planes(planes_),
          rows(at::get_num_threads()) {}

    // The calling thread's row of splat i (the thread's buffer is allocated on first use).
    T* row(int32_t i) {
        std::vector<T>& buf = rows[at::get_thread_num()];
        if (buf.empty()) buf.assign(size_t(n) * stride, T(0));
        return buf.data() + int64_t(stride) * i;
    }

    // dL/d(alpha, z, f) of one (splat, pixel) pair through splat_alpha and rho_depth into splat i's row.
    template <Kind K> void add(const Pair<T>& p, const T* params, T opacity, int32_t i, T g_alpha, T g_z, const T* g_f) {
        T g_o, g_rho, g_dx, g_dy;
        splat_alpha_vjp(p.raw, opacity, p.clamped, g_alpha, g_o, g_rho);
        T* b = row(i);
        rho_depth_vjp<K>(params + int64_t(q) * i, p.dx, p.dy, p.use3d, g_rho, g_z, b + 3, g_dx, g_dy,
                         planes ? b + 3 + q + nf : nullptr);
        b[0] -= g_dx;
        b[1] -= g_dy;
        b[2] += g_o;
        for (int k = 0; k < nf; ++k) b[3 + q + k] += g_f[k];
    }

    void sum_into(T* g_center, T* g_opacity, T* g_params, T* g_feats, T* g_planes) const {
        for (const std::vector<T>& buf : rows) {
            if (buf.empty()) continue;
            for (int64_t i = 0; i < n; ++i) {
                const T* b = buf.data() + int64_t(stride) * i;
                g_center[2 * i] += b[0];
                g_center[2 * i + 1] += b[1];
                g_opacity[i] += b[2];
                for (int k = 0; k < q; ++k) g_params[int64_t(q) * i + k] += b[3 + k];
                for (int k = 0; k < nf; ++k) g_feats[int64_t(nf) * i + k] += b[3 + q + k];
                if (planes)
                    for (int k = 0; k < PLANE_PARAMS; ++k) g_planes[PLANE_PARAMS * i + k] += b[3 + q + nf + k];
            }
        }
    }
};

template <Kind K, typename T>
void forward_tiles(const Bins& bins, const double* box, const T* center, const T* opacity, const T* params, int q,
                   const T* feats, int nf, int width, int height, T near, T far, T* image, T* aux, int32_t* last,
                   int32_t* median_pos) {
    const int32_t* sorted = bins.sorted_ids.data_ptr<int32_t>();
    const int32_t* ranges = bins.ranges.data_ptr<int32_t>();
    const int out_c = nf + 4;
    for_each_tile(bins.tiles_x, bins.tiles_y, bins.tile_size, width, height, [&](const Tile& tile) {
        std::vector<PixelState<T, MAX_FEATURES>> state(size_t(tile.ts) * tile.ts);
        for (auto& s : state) pixel_init(s, false);
        int open = tile.w * tile.h;  // pixels still compositing
        for (int32_t pos = ranges[2 * tile.index]; pos < ranges[2 * tile.index + 1] && open > 0; ++pos) {
            const int32_t i = sorted[pos];
            for_box_pixels(box, i, tile, width, height, [&](int k, int x, int y) {
                PixelState<T, MAX_FEATURES>& s = state[k];
                if (s.done) return;
                const Pair<T> p = eval_pair<K>(center, opacity, params, q, i, T(x) + T(0.5), T(y) + T(0.5), near);
                composite_step(s, p.alpha, p.z, feats + int64_t(nf) * i, nf, pos, near, far);
                open -= s.done;
            });
        }
        for_tile_pixels(tile, width, [&](int k, int64_t pix) {
            pixel_write(state[k], nf, image + pix * out_c, aux + pix * AUX_CHANNELS);
            last[pix] = state[k].last;
            median_pos[pix] = state[k].median_pos;
        });
    });
}

template <Kind K, typename T>
void backward_tiles(const int32_t* sorted, const int32_t* ranges, int tiles_x, int tiles_y, int ts, int64_t n,
                    const double* box, const T* center, const T* opacity, const T* params, int q, const T* feats,
                    int nf, int width, int height, T near, T far, const T* image, const T* aux, const int32_t* last,
                    const int32_t* median_pos, const T* grad_image, T* g_center, T* g_opacity, T* g_params,
                    T* g_feats, T* g_planes) {
    const int out_c = nf + 4;
    GradBuffers<T> grads(n, q, nf, g_planes != nullptr);
    for_each_tile(tiles_x, tiles_y, ts, width, height, [&](const Tile& tile) {
        std::vector<PixelGrad<T, MAX_FEATURES>> state(size_t(ts) * ts);
        int32_t top = -1;  // the tile's last composited list position
        for_tile_pixels(tile, width, [&](int k, int64_t pix) {
            pixel_grad_init(state[k], grad_image + pix * out_c, image + pix * out_c, aux + pix * AUX_CHANNELS, nf,
                            median_pos[pix]);
            top = std::max(top, last[pix]);
        });
        for (int32_t pos = top; pos >= ranges[2 * tile.index]; --pos) {
            const int32_t i = sorted[pos];
            for_box_pixels(box, i, tile, width, height, [&](int k, int x, int y) {
                if (pos > last[int64_t(y) * width + x]) return;
                const Pair<T> p = eval_pair<K>(center, opacity, params, q, i, T(x) + T(0.5), T(y) + T(0.5), near);
                if (p.alpha <= T(0)) return;
                T g_alpha, g_z, g_f[MAX_FEATURES];
                composite_step_vjp(state[k], p.alpha, p.z, feats + int64_t(nf) * i, nf, pos, near, far, g_alpha, g_z, g_f);
                grads.template add<K>(p, params, opacity[i], i, g_alpha, g_z, g_f);
            });
        }
    });
    grads.sum_into(g_center, g_opacity, g_params, g_feats, g_planes);
}

// composite.composite_layered over one tile's list [begin, end): pass 1 finds each pixel's nearest
// hit depth and runs the sort-order state (median and distortion only: the layers replace its
// features, A and D), from which `layer_band` sets the pixel's layer (returned in `bands`); pass 2
// runs the layers.
template <Kind K, typename T>
void layered_pass(const int32_t* sorted, int32_t begin, int32_t end, const double* box, const Tile& tile, int width,
                  int height, const T* center, const T* opacity, const T* params, int q, const T* feats, int nf,
                  T near, T far, const LayerSpec<T>& spec, std::vector<LayerBand<T>>& bands,
                  std::vector<PixelState<T, 0>>& state, std::vector<LayerState<T, MAX_FEATURES>>& layers) {
    const size_t pixels = size_t(tile.ts) * tile.ts;
    std::vector<T> nearest(pixels, std::numeric_limits<T>::infinity());
    state.resize(pixels);
    layers.resize(pixels);
    for (size_t k = 0; k < pixels; ++k) {
        pixel_init(state[k], false);
        layer_init(layers[k]);
    }
    for (int32_t pos = begin; pos < end; ++pos) {
        const int32_t i = sorted[pos];
        for_box_pixels(box, i, tile, width, height, [&](int k, int x, int y) {
            const Pair<T> p = eval_pair<K>(center, opacity, params, q, i, T(x) + T(0.5), T(y) + T(0.5), near);
            nearest_step(nearest[k], p.alpha, p.z);
            if (!state[k].done) composite_step(state[k], p.alpha, p.z, feats + int64_t(nf) * i, nf, pos, near, far);
        });
    }
    bands.resize(pixels);
    for (size_t k = 0; k < pixels; ++k) bands[k] = layer_band(spec, nearest[k], state[k]);
    for (int32_t pos = begin; pos < end; ++pos) {
        const int32_t i = sorted[pos];
        for_box_pixels(box, i, tile, width, height, [&](int k, int x, int y) {
            const Pair<T> p = eval_pair<K>(center, opacity, params, q, i, T(x) + T(0.5), T(y) + T(0.5), near);
            layer_step(layers[k], p.alpha, p.z, feats + int64_t(nf) * i, nf, bands[k], pos);
        });
    }
}

template <Kind K, typename T>
void forward_tiles_layered(const Bins& bins, const double* box, const T* center, const T* opacity, const T* params,
                           int q, const T* feats, int nf, int width, int height, T near, T far,
                           LayerSpec<T> spec, T* image, T* aux, int32_t* last, int32_t* median_pos) {
    const int32_t* sorted = bins.sorted_ids.data_ptr<int32_t>();
    const int32_t* ranges = bins.ranges.data_ptr<int32_t>();
    const int out_c = nf + 4;
    for_each_tile(bins.tiles_x, bins.tiles_y, bins.tile_size, width, height, [&](const Tile& tile) {
        std::vector<LayerBand<T>> bands;
        std::vector<PixelState<T, 0>> state;
        std::vector<LayerState<T, MAX_FEATURES>> layers;
        layered_pass<K>(sorted, ranges[2 * tile.index], ranges[2 * tile.index + 1], box, tile, width, height, center,
                        opacity, params, q, feats, nf, near, far, spec, bands, state, layers);
        for_tile_pixels(tile, width, [&](int k, int64_t pix) {
            pixel_write(state[k], nf, image + pix * out_c, aux + pix * AUX_CHANNELS);
            layer_write(layers[k], nf, image + pix * out_c);
            last[pix] = state[k].last;
            median_pos[pix] = state[k].median_pos;
        });
    });
}

// The backward of forward_tiles_layered. Each tile re-runs its two forward passes (the layer sums
// are not stored), then visits its whole list back to front: `layer_step_vjp` for the features, A
// and D, `composite_step_vjp` (with zero feature/A/D gradients) for the median and distortion.
template <Kind K, typename T>
void backward_tiles_layered(const int32_t* sorted, const int32_t* ranges, int tiles_x, int tiles_y, int ts, int64_t n,
                            const double* box, const T* center, const T* opacity, const T* params, int q,
                            const T* feats, int nf, int width, int height, T near, T far, LayerSpec<T> spec,
                            const T* grad_image, T* g_center, T* g_opacity, T* g_params, T* g_feats, T* g_planes) {
    const int out_c = nf + 4;
    GradBuffers<T> grads(n, q, nf, g_planes != nullptr);
    for_each_tile(tiles_x, tiles_y, ts, width, height, [&](const Tile& tile) {
        const int32_t begin = ranges[2 * tile.index], end = ranges[2 * tile.index + 1];
        std::vector<LayerBand<T>> bands;
        std::vector<PixelState<T, 0>> state;
        std::vector<LayerState<T, MAX_FEATURES>> layers;
        layered_pass<K>(sorted, begin, end, box, tile, width, height, center, opacity, params, q, feats, nf, near,
                        far, spec, bands, state, layers);
        std::vector<LayerGrad<T, MAX_FEATURES>> layer_grads(bands.size());
        std::vector<PixelGrad<T, 0>> sort_grads(bands.size());
        for_tile_pixels(tile, width, [&](int k, int64_t pix) {
            const T* grad = grad_image + pix * out_c;
            layer_grad_init(layer_grads[k], layers[k], grad, nf);
            sort_grad_init(sort_grads[k], state[k], grad[nf + 2], grad[nf + 3]);
        });
        for (int32_t pos = end - 1; pos >= begin; --pos) {
            const int32_t i = sorted[pos];
            const T* fi = feats + int64_t(nf) * i;
            for_box_pixels(box, i, tile, width, height, [&](int k, int x, int y) {
                const Pair<T> p = eval_pair<K>(center, opacity, params, q, i, T(x) + T(0.5), T(y) + T(0.5), near);
                if (p.alpha <= T(0)) return;
                T g_alpha, g_z, g_f[MAX_FEATURES];
                bool contributes = layer_step_vjp(layer_grads[k], p.alpha, p.z, fi, nf, bands[k], pos, g_alpha, g_z, g_f);
                if (pos <= state[k].last) {
                    T ga, gz;
                    composite_step_vjp(sort_grads[k], p.alpha, p.z, fi, nf, pos, near, far, ga, gz,
                                       static_cast<T*>(nullptr));
                    g_alpha += ga;
                    g_z += gz;
                    contributes = true;
                }
                if (contributes) grads.template add<K>(p, params, opacity[i], i, g_alpha, g_z, g_f);
            });
        }
    });
    grads.sum_into(g_center, g_opacity, g_params, g_feats, g_planes);
}

void check_inputs(const torch::Tensor& center, const torch::Tensor& opacity, const torch::Tensor& params,
                  const torch::Tensor& feats, int kind) {
    TORCH_CHECK(kind == 0 || kind == 1, "rasterizer_cuda host: kind must be 0 (surfel) or 1 (gaussian)");
    const int want_q = kind == 0 ? SURFEL_PARAMS : GAUSSIAN_PARAMS;
    TORCH_CHECK(params.dim() == 2 && params.size(1) == want_q, "rasterizer_cuda host: params must be [N,", want_q, "]");
    TORCH_CHECK(feats.dim() == 2 && feats.size(1) <= MAX_FEATURES, "rasterizer_cuda host: at most ", MAX_FEATURES,
                " features per splat");
    TORCH_CHECK(center.size(0) == params.size(0) && opacity.size(0) == params.size(0) && feats.size(0) == params.size(0),
                "rasterizer_cuda host: inputs disagree on N");
}

}  // namespace

std::vector<torch::Tensor> rasterize_forward(torch::Tensor center, torch::Tensor opacity, torch::Tensor params,
                                             torch::Tensor feats, torch::Tensor box, torch::Tensor visible,
                                             torch::Tensor depth, int64_t kind, int64_t width, int64_t height,
                                             double near, double far, int64_t tile_size, bool poison,
                                             double layer_tolerance, bool median_anchor) {
    check_inputs(center, opacity, params, feats, int(kind));
    TORCH_CHECK(tile_size > 0, "rasterizer_cuda host: tile_size must be positive");
    TORCH_CHECK(layer_tolerance >= 0, "rasterizer_cuda host: layer_tolerance must be >= 0");
    center = center.contiguous();
    opacity = opacity.contiguous();
    params = params.contiguous();
    feats = feats.contiguous();
    box = box.to(torch::kFloat64).contiguous();
    Bins bins = bin_splats(box, visible, depth, int(width), int(height), int(tile_size));
    const int nf = int(feats.size(1));
    auto image = torch::empty({height, width, nf + 4}, feats.options());
    auto aux = torch::empty({height, width, AUX_CHANNELS}, feats.options());
    auto last = torch::empty({height, width}, torch::kInt32);
    auto median_pos = torch::empty({height, width}, torch::kInt32);
    if (poison) {
        image.fill_(std::numeric_limits<double>::quiet_NaN());
        aux.fill_(std::numeric_limits<double>::quiet_NaN());
        last.fill_(std::numeric_limits<int32_t>::min());
        median_pos.fill_(std::numeric_limits<int32_t>::min());
    }
    AT_DISPATCH_FLOATING_TYPES(feats.scalar_type(), "rasterize_forward_host", [&] {
        using T = scalar_t;
        if (layer_tolerance > 0) {
            const LayerSpec<T> spec{T(1.0 + layer_tolerance), T(1.0 - layer_tolerance), median_anchor};
            auto fn = kind == 0 ? forward_tiles_layered<Kind::Surfel, T> : forward_tiles_layered<Kind::Gaussian, T>;
            fn(bins, box.data_ptr<double>(), center.data_ptr<T>(), opacity.data_ptr<T>(), params.data_ptr<T>(),
               int(params.size(1)), feats.data_ptr<T>(), nf, int(width), int(height), T(near), T(far), spec,
               image.data_ptr<T>(), aux.data_ptr<T>(), last.data_ptr<int32_t>(), median_pos.data_ptr<int32_t>());
            return;
        }
        auto fn = kind == 0 ? forward_tiles<Kind::Surfel, T> : forward_tiles<Kind::Gaussian, T>;
        fn(bins, box.data_ptr<double>(), center.data_ptr<T>(), opacity.data_ptr<T>(), params.data_ptr<T>(),
           int(params.size(1)), feats.data_ptr<T>(), nf, int(width), int(height), T(near), T(far), image.data_ptr<T>(), aux.data_ptr<T>(),
           last.data_ptr<int32_t>(), median_pos.data_ptr<int32_t>());
    });
    auto meta = torch::tensor({int64_t(bins.tiles_x), int64_t(bins.tiles_y), int64_t(bins.tile_size)}, torch::kInt64);
    return {image, aux, last, median_pos, bins.sorted_ids, bins.ranges, bins.on_screen, meta};
}

std::vector<torch::Tensor> rasterize_backward(torch::Tensor center, torch::Tensor opacity, torch::Tensor params,
                                              torch::Tensor feats, int64_t kind, int64_t width, int64_t height,
                                              double near, double far, torch::Tensor image, torch::Tensor aux,
                                              torch::Tensor last, torch::Tensor median_pos, torch::Tensor sorted_ids,
                                              torch::Tensor ranges, torch::Tensor meta, torch::Tensor grad_image,
                                              double layer_tolerance, bool median_anchor, bool planes,
                                              torch::Tensor box) {
    check_inputs(center, opacity, params, feats, int(kind));
    TORCH_CHECK(!planes || kind == 0, "rasterizer_cuda host: screen planes are for surfels");
    center = center.contiguous();
    opacity = opacity.contiguous();
    params = params.contiguous();
    feats = feats.contiguous();
    grad_image = grad_image.contiguous();
    box = box.to(torch::kFloat64).contiguous();
    TORCH_CHECK(box.dim() == 2 && box.size(0) == center.size(0) && box.size(1) == 4,
                "rasterizer_cuda host: box must be [N,4], as in the forward");
    auto g_center = torch::zeros_like(center);
    auto g_opacity = torch::zeros_like(opacity);
    auto g_params = torch::zeros_like(params);
    auto g_feats = torch::zeros_like(feats);
    auto g_planes = torch::zeros({planes ? center.size(0) : int64_t(0), int64_t(PLANE_PARAMS)}, center.options());
    const int64_t* m = meta.data_ptr<int64_t>();
    const int nf = int(feats.size(1));
    AT_DISPATCH_FLOATING_TYPES(feats.scalar_type(), "rasterize_backward_host", [&] {
        using T = scalar_t;
        if (layer_tolerance > 0) {
            const LayerSpec<T> spec{T(1.0 + layer_tolerance), T(1.0 - layer_tolerance), median_anchor};
            auto fn = kind == 0 ? backward_tiles_layered<Kind::Surfel, T> : backward_tiles_layered<Kind::Gaussian, T>;
            fn(sorted_ids.data_ptr<int32_t>(), ranges.data_ptr<int32_t>(), int(m[0]), int(m[1]), int(m[2]),
               center.size(0), box.data_ptr<double>(), center.data_ptr<T>(), opacity.data_ptr<T>(), params.data_ptr<T>(),
               int(params.size(1)), feats.data_ptr<T>(), nf, int(width), int(height), T(near), T(far), spec,
               grad_image.data_ptr<T>(), g_center.data_ptr<T>(), g_opacity.data_ptr<T>(), g_params.data_ptr<T>(),
               g_feats.data_ptr<T>(), planes ? g_planes.data_ptr<T>() : nullptr);
            return;
        }
        auto fn = kind == 0 ? backward_tiles<Kind::Surfel, T> : backward_tiles<Kind::Gaussian, T>;
        fn(sorted_ids.data_ptr<int32_t>(), ranges.data_ptr<int32_t>(), int(m[0]), int(m[1]), int(m[2]),
           center.size(0), box.data_ptr<double>(), center.data_ptr<T>(), opacity.data_ptr<T>(), params.data_ptr<T>(),
           int(params.size(1)), feats.data_ptr<T>(),
           nf, int(width), int(height), T(near), T(far), image.data_ptr<T>(), aux.data_ptr<T>(),
           last.data_ptr<int32_t>(), median_pos.data_ptr<int32_t>(), grad_image.data_ptr<T>(),
           g_center.data_ptr<T>(), g_opacity.data_ptr<T>(), g_params.data_ptr<T>(), g_feats.data_ptr<T>(),
           planes ? g_planes.data_ptr<T>() : nullptr);
    });
    return {g_center, g_opacity, g_params, g_feats, g_planes};
}

// The fused per-splat preprocessing (preprocess_math.h) over all splats, in parallel.
template <typename T> void preprocess_loop(const PreprocessArgs<T>& a, int64_t n, bool backward) {
    at::parallel_for(0, n, 256, [&](int64_t begin, int64_t end) {
        for (int64_t i = begin; i < end; ++i) {
            if (backward)
                preprocess_splat_vjp(a, i);
            else
                preprocess_splat(a, i);
        }
    });
}

std::vector<torch::Tensor> preprocess_forward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                              torch::Tensor opacities, torch::Tensor colors, torch::Tensor viewmat,
                                              torch::Tensor K, int64_t kind, int64_t sh_degree, int64_t width,
                                              int64_t height, double near, double far, int64_t lowpass, double eps2d,
                                              bool antialiased) {
    TORCH_CHECK(means.device().is_cpu(), "rasterizer_cuda host: means must be a CPU tensor");
    const PreprocessConfig c{kind, sh_degree, width, height, lowpass, near, far, eps2d, antialiased};
    std::vector<torch::Tensor> out;
    AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "preprocess_forward_host", [&] {
        out = preprocess_forward_op<scalar_t>(means, quats, scales, opacities, colors, viewmat, K, c,
                                              preprocess_loop<scalar_t>);
    });
    return out;
}

std::vector<torch::Tensor> preprocess_backward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                               torch::Tensor opacities, torch::Tensor colors, torch::Tensor viewmat,
                                               torch::Tensor K, int64_t kind, int64_t sh_degree, int64_t width,
                                               int64_t height, double near, double far, int64_t lowpass, double eps2d,
                                               bool antialiased, torch::Tensor g_center, torch::Tensor g_params,
                                               torch::Tensor g_feats, torch::Tensor g_opacity, torch::Tensor g_planes) {
    TORCH_CHECK(means.device().is_cpu(), "rasterizer_cuda host: means must be a CPU tensor");
    const PreprocessConfig c{kind, sh_degree, width, height, lowpass, near, far, eps2d, antialiased};
    std::vector<torch::Tensor> out;
    AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "preprocess_backward_host", [&] {
        out = preprocess_backward_op<scalar_t>(means, quats, scales, opacities, colors, viewmat, K, c, g_center,
                                               g_params, g_feats, g_opacity, g_planes, preprocess_loop<scalar_t>);
    });
    return out;
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
    m.def("rasterize_forward", &rasterize_forward, "tile rasterizer forward (host build)");
    m.def("rasterize_backward", &rasterize_backward, "tile rasterizer backward (host build)");
    m.def("preprocess_forward", &preprocess_forward, "fused per-splat preprocessing (host build)");
    m.def("preprocess_backward", &preprocess_backward, "its backward (host build)");
}

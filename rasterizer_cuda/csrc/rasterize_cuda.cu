// CUDA kernels of the tile rasterizer: per-splat tile counting, duplication into (tile, depth) keys,
// radix sort (cub), tile ranges, per-tile front-to-back compositing with early stop, and the backward
// pass back to front with warp-reduced atomics. The per-splat and per-pixel math is rasterize_math.h,
// shared with the host build (rasterize_host.cpp) that the CPU tests run.
#include <c10/cuda/CUDAStream.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/extension.h>

#include <cub/cub.cuh>

#include "preprocess_ops.h"
#include "rasterize_math.h"

using namespace r2d;

#define R2D_CUDA_CHECK(expr)                                                                         \
    do {                                                                                             \
        const cudaError_t err_ = (expr);                                                             \
        TORCH_CHECK(err_ == cudaSuccess, "rasterizer_cuda: ", #expr, " failed: ", cudaGetErrorString(err_)); \
    } while (0)
#define R2D_LAUNCH_CHECK() R2D_CUDA_CHECK(cudaGetLastError())

namespace {

constexpr int BLOCK = TILE_SIZE * TILE_SIZE;
constexpr int LINEAR_THREADS = 256;

int blocks_for(int64_t n) { return int((n + LINEAR_THREADS - 1) / LINEAR_THREADS); }

// binning.bin_splats, step 1: tiles touched by each splat.
__global__ void count_tiles_kernel(int64_t n, const double* __restrict__ box, const bool* __restrict__ visible,
                                   int width, int height, int32_t* __restrict__ rects, int64_t* __restrict__ counts) {
    const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
    if (i >= n) return;
    int rect[4];
    counts[i] = tile_rect(box + 4 * i, visible[i], width, height, TILE_SIZE, rect);
    for (int k = 0; k < 4; ++k) rects[4 * i + k] = rect[k];
}

// Step 2: one (tile, depth) key and splat id per touched tile, at the splat's offset.
__global__ void duplicate_kernel(int64_t n, const int32_t* __restrict__ rects, const int64_t* __restrict__ ends,
                                 const int64_t* __restrict__ counts, const float* __restrict__ depth, int tiles_x,
                                 uint64_t* __restrict__ keys, int32_t* __restrict__ ids) {
    const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
    if (i >= n || counts[i] == 0) return;
    int64_t out = ends[i] - counts[i];
    const int32_t* r = rects + 4 * i;
    for (int ty = r[2]; ty <= r[3]; ++ty)
        for (int tx = r[0]; tx <= r[1]; ++tx) {
            keys[out] = pair_key(ty * tiles_x + tx, depth[i]);
            ids[out] = int32_t(i);
            ++out;
        }
}

// Step 4: [start, end) of every tile in the sorted pairs.
__global__ void tile_ranges_kernel(int64_t p, const uint64_t* __restrict__ keys, int32_t* __restrict__ ranges) {
    const int64_t k = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
    if (k >= p) return;
    const uint32_t tile = uint32_t(keys[k] >> 32);
    if (k == 0 || uint32_t(keys[k - 1] >> 32) != tile) ranges[2 * tile] = int32_t(k);
    if (k == p - 1 || uint32_t(keys[k + 1] >> 32) != tile) ranges[2 * tile + 1] = int32_t(k + 1);
}

template <Kind K> constexpr int params_of() { return K == Kind::Surfel ? SURFEL_PARAMS : GAUSSIAN_PARAMS; }
// Splats per shared-memory batch: a surfel slot is 72 B, a Gaussian's 36 B, so a batch is 9 KiB
// either way (features are read from global memory, only for the pairs that pass the alpha test).
template <Kind K> constexpr int batch_of() { return K == Kind::Surfel ? BLOCK / 2 : BLOCK; }

// One batch of B splats in shared memory (what every thread of a tile reads per splat).
template <int Q, int B> struct SplatBatch {
    int32_t id[B];
    float center[B][2];
    float opacity[B];
    float cutoff[B];
    float params[B][Q];

    // Thread `slot` (< B) loads splat i.
    __device__ void load(int slot, int32_t i, const float* __restrict__ center_g, const float* __restrict__ opacity_g,
                         const float* __restrict__ params_g) {
        id[slot] = i;
        center[slot][0] = center_g[2 * i];
        center[slot][1] = center_g[2 * i + 1];
        opacity[slot] = opacity_g[i];
        cutoff[slot] = opacity_cutoff_sq(opacity_g[i]);
#pragma unroll
        for (int c = 0; c < Q; ++c) params[slot][c] = params_g[int64_t(Q) * i + c];
    }
};

// This thread's pixel: the block is one TILE_SIZE x TILE_SIZE tile (blockIdx.x), one thread per pixel.
struct TilePixel {
    int tile, x, y;
    bool inside;  // the tile may stick out of the image
};

__device__ __forceinline__ TilePixel tile_pixel(int tiles_x, int width, int height) {
    const int tile = blockIdx.x;
    const int x = (tile % tiles_x) * TILE_SIZE + int(threadIdx.x) % TILE_SIZE;
    const int y = (tile / tiles_x) * TILE_SIZE + int(threadIdx.x) / TILE_SIZE;
    return {tile, x, y, x < width && y < height};
}

// The (splat, pixel) pair of batch slot j at pixel centre (pix_x, pix_y): alpha, depth and what the
// vjp needs.
template <Kind K, int Q, int B> struct SlotPair {
    float dx, dy, rho, z, raw, alpha;
    bool use3d, clamped;

    __device__ __forceinline__ SlotPair(const SplatBatch<Q, B>& b, int j, float pix_x, float pix_y, float near) {
        dx = pix_x - b.center[j][0];
        dy = pix_y - b.center[j][1];
        rho_depth<K>(b.params[j], dx, dy, rho, z, use3d);
        alpha = splat_alpha(rho, z, b.opacity[j], b.cutoff[j], near, raw, clamped);
    }
};

// composite.composite over one tile: one thread per pixel, splats streamed through shared memory.
template <Kind K, int CAP>
__global__ void __launch_bounds__(BLOCK)
forward_kernel(const int32_t* __restrict__ sorted, const int32_t* __restrict__ ranges, int tiles_x,
               const float* __restrict__ center, const float* __restrict__ opacity, const float* __restrict__ params,
               const float* __restrict__ feats, int nf, int width, int height, float near, float far,
               float* __restrict__ image, float* __restrict__ aux, int32_t* __restrict__ last,
               int32_t* __restrict__ median_pos) {
    constexpr int Q = params_of<K>(), B = batch_of<K>();
    __shared__ SplatBatch<Q, B> b;
    const auto [tile, x, y, inside] = tile_pixel(tiles_x, width, height);
    const int start = ranges[2 * tile], end = ranges[2 * tile + 1];
    const float pix_x = float(x) + 0.5f, pix_y = float(y) + 0.5f;
    PixelState<float, CAP> s;
    pixel_init(s, !inside);
    for (int batch = start; batch < end; batch += B) {
        if (__syncthreads_and(s.done)) break;  // also: every thread is done with the previous batch
        const int k = batch + int(threadIdx.x);
        if (int(threadIdx.x) < B && k < end) b.load(threadIdx.x, sorted[k], center, opacity, params);
        __syncthreads();
        const int count = min(B, end - batch);
        for (int j = 0; j < count && !s.done; ++j) {
            const SlotPair<K, Q, B> p(b, j, pix_x, pix_y, near);
            composite_step(s, p.alpha, p.z, feats + int64_t(nf) * b.id[j], nf, batch + j, near, far);
        }
    }
    if (!inside) return;
    const int64_t pix = int64_t(y) * width + x;
    pixel_write(s, nf, image + pix * (nf + 4), aux + AUX_CHANNELS * pix);
    last[pix] = s.last;
    median_pos[pix] = s.median_pos;
}

__device__ __forceinline__ float warp_sum(float v) {
#pragma unroll
    for (int off = 16; off > 0; off >>= 1) v += __shfl_down_sync(0xffffffffu, v, off);
    return v;
}

// Sums one splat's gradients over the warp with shuffles and adds them once per warp (the screen
// planes' too when g_planes is not null).
template <int Q, int CAP>
__device__ __forceinline__ void add_splat_grads(int32_t i, int nf, float g_dx, float g_dy, float g_o, float* gq,
                                                float* gf, float* gpl, float* __restrict__ g_center,
                                                float* __restrict__ g_opacity, float* __restrict__ g_params,
                                                float* __restrict__ g_feats, float* __restrict__ g_planes) {
    g_dx = warp_sum(g_dx);
    g_dy = warp_sum(g_dy);
    g_o = warp_sum(g_o);
#pragma unroll
    for (int c = 0; c < Q; ++c) gq[c] = warp_sum(gq[c]);
#pragma unroll
    for (int c = 0; c < CAP; ++c)
        if (c < nf) gf[c] = warp_sum(gf[c]);
    if (g_planes != nullptr) {
#pragma unroll
        for (int c = 0; c < PLANE_PARAMS; ++c) gpl[c] = warp_sum(gpl[c]);
    }
    if (int(threadIdx.x) % 32 == 0) {
        atomicAdd(g_center + 2 * i, -g_dx);
        atomicAdd(g_center + 2 * i + 1, -g_dy);
        atomicAdd(g_opacity + i, g_o);
#pragma unroll
        for (int c = 0; c < Q; ++c) atomicAdd(g_params + int64_t(Q) * i + c, gq[c]);
#pragma unroll
        for (int c = 0; c < CAP; ++c)
            if (c < nf) atomicAdd(g_feats + int64_t(nf) * i + c, gf[c]);
        if (g_planes != nullptr) {
#pragma unroll
            for (int c = 0; c < PLANE_PARAMS; ++c) atomicAdd(g_planes + int64_t(PLANE_PARAMS) * i + c, gpl[c]);
        }
    }
}

// The back-to-front pass of a backward kernel over list positions [start, stop), batch by batch
// through shared memory: for each splat at k <= my_last with alpha > 0 at this pixel,
// vjp(f, k, alpha, z, g_alpha, g_z, g_f) gives the compositing gradients (f: the splat's features
// in global memory; returns false where they are all zero), which go through splat_alpha and
// rho_depth and are added once per warp (skipped when no lane of the warp has any); g_planes (null =
// not wanted) gets the screen planes' share (surfel_rho_depth_vjp). Every thread of the block must call it.
template <Kind K, int CAP, int Q, int B, typename Vjp>
__device__ void backward_list(SplatBatch<Q, B>& b, const int32_t* __restrict__ sorted, int start, int stop,
                              int my_last, bool inside, float pix_x, float pix_y, float near,
                              const float* __restrict__ center, const float* __restrict__ opacity,
                              const float* __restrict__ params, const float* __restrict__ feats, int nf,
                              float* __restrict__ g_center, float* __restrict__ g_opacity,
                              float* __restrict__ g_params, float* __restrict__ g_feats, float* __restrict__ g_planes,
                              const Vjp& vjp) {
    for (int batch_end = stop; batch_end > start; batch_end -= B) {
        const int batch_start = max(start, batch_end - B);
        __syncthreads();
        const int k_load = batch_start + int(threadIdx.x);
        if (int(threadIdx.x) < B && k_load < batch_end) b.load(threadIdx.x, sorted[k_load], center, opacity, params);
        __syncthreads();
        for (int k = batch_end - 1; k >= batch_start; --k) {
            const int j = k - batch_start;
            float gq[Q], gf[slots<CAP>()], gpl[PLANE_PARAMS], g_o = 0.f, g_dx = 0.f, g_dy = 0.f;
#pragma unroll
            for (int c = 0; c < Q; ++c) gq[c] = 0.f;
#pragma unroll
            for (int c = 0; c < PLANE_PARAMS; ++c) gpl[c] = 0.f;
#pragma unroll
            for (int c = 0; c < slots<CAP>(); ++c) gf[c] = 0.f;
            bool active = inside && k <= my_last;
            if (active) {
                const SlotPair<K, Q, B> p(b, j, pix_x, pix_y, near);
                float g_alpha, g_z, g_rho;
                active = p.alpha > 0.f && vjp(feats + int64_t(nf) * b.id[j], k, p.alpha, p.z, g_alpha, g_z, gf);
                if (active) {
                    splat_alpha_vjp(p.raw, b.opacity[j], p.clamped, g_alpha, g_o, g_rho);
                    // gpl always (a pointer chosen at run time would put it in local memory); it
                    // is summed and added only when g_planes is wanted
                    rho_depth_vjp<K>(b.params[j], p.dx, p.dy, p.use3d, g_rho, g_z, gq, g_dx, g_dy, gpl);
                }
            }
            if (!__any_sync(0xffffffffu, active)) continue;
            add_splat_grads<Q, CAP>(b.id[j], nf, g_dx, g_dy, g_o, gq, gf, gpl, g_center, g_opacity, g_params, g_feats,
                                    g_planes);
        }
    }
}

// The backward of forward_kernel: back to front from each pixel's last composited splat; the
// per-splat gradients of a warp are summed with shuffles, then added once per warp. (One block per
// SM is all it needs: ptxas otherwise holds the 8-slot surfel instance to 80 registers on sm_75-89
// and spills 24 B.)
template <Kind K, int CAP>
__global__ void __launch_bounds__(BLOCK, 1)
backward_kernel(const int32_t* __restrict__ sorted, const int32_t* __restrict__ ranges, int tiles_x,
                const float* __restrict__ center, const float* __restrict__ opacity, const float* __restrict__ params,
                const float* __restrict__ feats, int nf, int width, int height, float near, float far,
                const float* __restrict__ image, const float* __restrict__ aux, const int32_t* __restrict__ last,
                const int32_t* __restrict__ median_pos, const float* __restrict__ grad_image,
                float* __restrict__ g_center, float* __restrict__ g_opacity, float* __restrict__ g_params,
                float* __restrict__ g_feats, float* __restrict__ g_planes) {
    constexpr int Q = params_of<K>(), B = batch_of<K>();
    __shared__ SplatBatch<Q, B> b;
    __shared__ int32_t s_block_last;
    const auto [tile, x, y, inside] = tile_pixel(tiles_x, width, height);
    const int start = ranges[2 * tile];
    const float pix_x = float(x) + 0.5f, pix_y = float(y) + 0.5f;

    PixelGrad<float, CAP> g;
    int32_t my_last = -1;
    if (inside) {
        const int64_t pix = int64_t(y) * width + x;
        pixel_grad_init(g, grad_image + pix * (nf + 4), image + pix * (nf + 4), aux + AUX_CHANNELS * pix, nf,
                        median_pos[pix]);
        my_last = last[pix];
    }
    if (threadIdx.x == 0) s_block_last = -1;
    __syncthreads();
    atomicMax(&s_block_last, my_last);
    __syncthreads();
    const int stop = s_block_last + 1;

    backward_list<K, CAP>(b, sorted, start, stop, my_last, inside, pix_x, pix_y, near, center, opacity, params, feats,
                          nf, g_center, g_opacity, g_params, g_feats, g_planes,
                          [&](const float* f, int k, float alpha, float z, float& g_alpha, float& g_z, float* gf) {
                              composite_step_vjp(g, alpha, z, f, nf, k, near, far, g_alpha, g_z, gf);
                              return true;
                          });
}

// Streams the tile's list [start, end) through shared memory in batches and calls visit(slot, pos)
// for each splat. Every thread of the block must call it (it synchronises).
template <int Q, int B, typename Visit>
__device__ void stream_list(SplatBatch<Q, B>& b, const int32_t* __restrict__ sorted, int start, int end,
                            const float* __restrict__ center, const float* __restrict__ opacity,
                            const float* __restrict__ params, const Visit& visit) {
    for (int batch = start; batch < end; batch += B) {
        __syncthreads();
        const int k = batch + int(threadIdx.x);
        if (int(threadIdx.x) < B && k < end) b.load(threadIdx.x, sorted[k], center, opacity, params);
        __syncthreads();
        const int count = min(B, end - batch);
        for (int j = 0; j < count; ++j) visit(j, batch + j);
    }
}

// composite.composite_layered over one tile's list [start, end), streamed twice: pass 1 the
// nearest hit depth and the sort-order state (median and distortion only: the layers replace its
// features, A and D), from which `layer_band` sets the pixel's layer; pass 2 the layers. Returns
// the layer. Every thread of the block must call it.
template <Kind K, int CAP, int Q, int B>
__device__ LayerBand<float> layered_pass(SplatBatch<Q, B>& b, const int32_t* __restrict__ sorted, int start, int end,
                                         const float* __restrict__ center, const float* __restrict__ opacity,
                                         const float* __restrict__ params, const float* __restrict__ feats, int nf,
                                         float pix_x, float pix_y, float near, float far, LayerSpec<float> spec,
                                         bool inside, PixelState<float, 0>& s, LayerState<float, CAP>& l) {
    float nearest = INFINITY;
    pixel_init(s, !inside);
    stream_list(b, sorted, start, end, center, opacity, params, [&](int j, int pos) {
        const SlotPair<K, Q, B> p(b, j, pix_x, pix_y, near);
        nearest_step(nearest, p.alpha, p.z);
        if (!s.done) composite_step(s, p.alpha, p.z, feats + int64_t(nf) * b.id[j], nf, pos, near, far);
    });
    const LayerBand<float> band = layer_band(spec, nearest, s);
    layer_init(l);
    stream_list(b, sorted, start, end, center, opacity, params, [&](int j, int pos) {
        const SlotPair<K, Q, B> p(b, j, pix_x, pix_y, near);
        layer_step(l, p.alpha, p.z, feats + int64_t(nf) * b.id[j], nf, band, pos);
    });
    return band;
}

// composite.composite_layered over one tile (no early stop: a front-layer splat may come anywhere
// in the list).
template <Kind K, int CAP>
__global__ void __launch_bounds__(BLOCK)
forward_layered_kernel(const int32_t* __restrict__ sorted, const int32_t* __restrict__ ranges, int tiles_x,
                       const float* __restrict__ center, const float* __restrict__ opacity,
                       const float* __restrict__ params, const float* __restrict__ feats, int nf, int width,
                       int height, float near, float far, LayerSpec<float> spec, float* __restrict__ image,
                       float* __restrict__ aux, int32_t* __restrict__ last, int32_t* __restrict__ median_pos) {
    constexpr int Q = params_of<K>(), B = batch_of<K>();
    __shared__ SplatBatch<Q, B> b;
    const auto [tile, x, y, inside] = tile_pixel(tiles_x, width, height);
    PixelState<float, 0> s;
    LayerState<float, CAP> l;
    layered_pass<K, CAP>(b, sorted, ranges[2 * tile], ranges[2 * tile + 1], center, opacity, params, feats, nf,
                         float(x) + 0.5f, float(y) + 0.5f, near, far, spec, inside, s, l);
    if (!inside) return;
    const int64_t pix = int64_t(y) * width + x;
    pixel_write(s, nf, image + pix * (nf + 4), aux + AUX_CHANNELS * pix);
    layer_write(l, nf, image + pix * (nf + 4));
    last[pix] = s.last;
    median_pos[pix] = s.median_pos;
}

// The backward of forward_layered_kernel: each pixel re-runs its two forward passes (the layer sums
// are not stored), then visits the whole list back to front: `layer_step_vjp` for the features, A
// and D, `composite_step_vjp` (no features) for the median and distortion.
template <Kind K, int CAP>
__global__ void __launch_bounds__(BLOCK)
backward_layered_kernel(const int32_t* __restrict__ sorted, const int32_t* __restrict__ ranges, int tiles_x,
                        const float* __restrict__ center, const float* __restrict__ opacity,
                        const float* __restrict__ params, const float* __restrict__ feats, int nf, int width,
                        int height, float near, float far, LayerSpec<float> spec, const float* __restrict__ grad_image,
                        float* __restrict__ g_center, float* __restrict__ g_opacity, float* __restrict__ g_params,
                        float* __restrict__ g_feats, float* __restrict__ g_planes) {
    constexpr int Q = params_of<K>(), B = batch_of<K>();
    __shared__ SplatBatch<Q, B> b;
    const auto [tile, x, y, inside] = tile_pixel(tiles_x, width, height);
    const int start = ranges[2 * tile], end = ranges[2 * tile + 1];
    const float pix_x = float(x) + 0.5f, pix_y = float(y) + 0.5f;
    PixelState<float, 0> s;
    LayerState<float, CAP> l;
    const LayerBand<float> band = layered_pass<K, CAP>(b, sorted, start, end, center, opacity, params, feats, nf, pix_x, pix_y,
                                             near, far, spec, inside, s, l);
    const float* grad = inside ? grad_image + (int64_t(y) * width + x) * (nf + 4) : nullptr;
    LayerGrad<float, CAP> lg;
    layer_grad_init(lg, l, grad, nf);
    PixelGrad<float, 0> g;
    sort_grad_init(g, s, grad ? grad[nf + 2] : 0.f, grad ? grad[nf + 3] : 0.f);
    backward_list<K, CAP>(b, sorted, start, end, end - 1, inside, pix_x, pix_y, near, center, opacity, params, feats,
                          nf, g_center, g_opacity, g_params, g_feats, g_planes,
                          [&](const float* f, int k, float alpha, float z, float& g_alpha, float& g_z, float* gf) {
                              bool contributes = layer_step_vjp(lg, alpha, z, f, nf, band, k, g_alpha, g_z, gf);
                              if (k <= s.last) {
                                  float ga, gz;
                                  composite_step_vjp(g, alpha, z, f, nf, k, near, far, ga, gz,
                                                     static_cast<float*>(nullptr));
                                  g_alpha += ga;
                                  g_z += gz;
                                  contributes = true;
                              }
                              return contributes;
                          });
}

// The instance of `kernel` for (kind, nf): register arrays of SMALL_FEATURES slots when nf fits,
// else MAX_FEATURES (every instance has the same signature).
#define R2D_PICK(kernel, kind, nf)                                                                        \
    ((kind) == 0 ? ((nf) <= SMALL_FEATURES ? kernel<Kind::Surfel, SMALL_FEATURES> : kernel<Kind::Surfel, MAX_FEATURES>) \
                 : ((nf) <= SMALL_FEATURES ? kernel<Kind::Gaussian, SMALL_FEATURES>                       \
                                           : kernel<Kind::Gaussian, MAX_FEATURES>))

void check_cuda(const torch::Tensor& t, const char* name, c10::ScalarType dtype) {
    TORCH_CHECK(t.is_cuda(), "rasterizer_cuda: ", name, " must be a CUDA tensor");
    TORCH_CHECK(t.scalar_type() == dtype, "rasterizer_cuda: ", name, " must be ", c10::toString(dtype));
}

// `t` is a CUDA tensor of `dtype` with `shape` on the device of `ref` (every tensor a kernel indexes).
void check_tensor(const torch::Tensor& t, const torch::Tensor& ref, const char* name, c10::ScalarType dtype,
                  std::vector<int64_t> shape) {
    check_cuda(t, name, dtype);
    TORCH_CHECK(t.device() == ref.device(), "rasterizer_cuda: ", name, " is on ", t.device(), ", center on ",
                ref.device());
    TORCH_CHECK(t.sizes() == c10::IntArrayRef(shape), "rasterizer_cuda: ", name, " has shape ", t.sizes(),
                ", expected ", c10::IntArrayRef(shape));
}

void check_inputs(const torch::Tensor& center, const torch::Tensor& opacity, const torch::Tensor& params,
                  const torch::Tensor& feats, int64_t kind) {
    TORCH_CHECK(kind == 0 || kind == 1, "rasterizer_cuda: kind must be 0 (surfel) or 1 (gaussian)");
    check_cuda(center, "center", torch::kFloat32);
    check_cuda(opacity, "opacities", torch::kFloat32);
    check_cuda(params, "pair_params", torch::kFloat32);
    check_cuda(feats, "feats", torch::kFloat32);
    const int64_t want_q = kind == 0 ? SURFEL_PARAMS : GAUSSIAN_PARAMS;
    TORCH_CHECK(params.dim() == 2 && params.size(1) == want_q, "rasterizer_cuda: pair_params must be [N,", want_q, "]");
    TORCH_CHECK(feats.dim() == 2 && feats.size(1) <= MAX_FEATURES, "rasterizer_cuda: at most ", MAX_FEATURES,
                " features per splat");
    const int64_t n = params.size(0);
    TORCH_CHECK(center.dim() == 2 && center.size(0) == n && center.size(1) == 2 && opacity.numel() == n &&
                    feats.size(0) == n,
                "rasterizer_cuda: inputs disagree on N");
    TORCH_CHECK(n < (int64_t(1) << 31), "rasterizer_cuda: too many splats");
}

// The fused per-splat preprocessing (preprocess_math.h): one thread per splat.
template <typename T> __global__ void preprocess_kernel(const PreprocessArgs<T> a, int64_t n) {
    const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
    if (i < n) preprocess_splat(a, i);
}

template <typename T> __global__ void preprocess_vjp_kernel(const PreprocessArgs<T> a, int64_t n) {
    const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
    if (i < n) preprocess_splat_vjp(a, i);
}

void preprocess_launch(const PreprocessArgs<float>& a, int64_t n, bool backward) {
    cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
    if (backward)
        preprocess_vjp_kernel<float><<<blocks_for(n), LINEAR_THREADS, 0, stream>>>(a, n);
    else
        preprocess_kernel<float><<<blocks_for(n), LINEAR_THREADS, 0, stream>>>(a, n);
    R2D_LAUNCH_CHECK();
}

}  // namespace

std::vector<torch::Tensor> preprocess_forward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                              torch::Tensor opacities, torch::Tensor colors, torch::Tensor viewmat,
                                              torch::Tensor K, int64_t kind, int64_t sh_degree, int64_t width,
                                              int64_t height, double near, double far, int64_t lowpass, double eps2d,
                                              bool antialiased) {
    check_cuda(means, "means", torch::kFloat32);
    const c10::cuda::CUDAGuard guard(means.device());
    const PreprocessConfig c{kind, sh_degree, width, height, lowpass, near, far, eps2d, antialiased};
    return preprocess_forward_op<float>(means, quats, scales, opacities, colors, viewmat, K, c, preprocess_launch);
}

std::vector<torch::Tensor> preprocess_backward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                               torch::Tensor opacities, torch::Tensor colors, torch::Tensor viewmat,
                                               torch::Tensor K, int64_t kind, int64_t sh_degree, int64_t width,
                                               int64_t height, double near, double far, int64_t lowpass, double eps2d,
                                               bool antialiased, torch::Tensor g_center, torch::Tensor g_params,
                                               torch::Tensor g_feats, torch::Tensor g_opacity, torch::Tensor g_planes) {
    check_cuda(means, "means", torch::kFloat32);
    const c10::cuda::CUDAGuard guard(means.device());
    const PreprocessConfig c{kind, sh_degree, width, height, lowpass, near, far, eps2d, antialiased};
    return preprocess_backward_op<float>(means, quats, scales, opacities, colors, viewmat, K, c, g_center, g_params,
                                         g_feats, g_opacity, g_planes, preprocess_launch);
}

std::vector<torch::Tensor> rasterize_forward(torch::Tensor center, torch::Tensor opacity, torch::Tensor params,
                                             torch::Tensor feats, torch::Tensor box, torch::Tensor visible,
                                             torch::Tensor depth, int64_t kind, int64_t width, int64_t height,
                                             double near, double far, int64_t tile_size, bool poison,
                                             double layer_tolerance, bool median_anchor) {
    check_inputs(center, opacity, params, feats, kind);
    TORCH_CHECK(layer_tolerance >= 0, "rasterizer_cuda: layer_tolerance must be >= 0");
    TORCH_CHECK(tile_size == TILE_SIZE, "rasterizer_cuda: the CUDA kernels use ", TILE_SIZE, "x", TILE_SIZE, " tiles");
    const int64_t n_in = params.size(0);
    check_tensor(opacity, center, "opacities", torch::kFloat32, {n_in});
    check_tensor(params, center, "pair_params", torch::kFloat32, {n_in, params.size(1)});
    check_tensor(feats, center, "feats", torch::kFloat32, {n_in, feats.size(1)});
    check_tensor(box, center, "box", torch::kFloat64, {n_in, 4});
    check_tensor(visible, center, "visible", torch::kBool, {n_in});
    check_tensor(depth, center, "depth", torch::kFloat32, {n_in});
    TORCH_CHECK(width > 0 && height > 0 && width * height < (int64_t(1) << 31), "rasterizer_cuda: bad image size");
    const c10::cuda::CUDAGuard guard(center.device());
    cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
    center = center.contiguous();
    opacity = opacity.contiguous();
    params = params.contiguous();
    feats = feats.contiguous();
    box = box.contiguous();
    visible = visible.contiguous();
    depth = depth.contiguous();
    const int64_t n = params.size(0);
    const int nf = int(feats.size(1));
    const int tiles_x = int((width + TILE_SIZE - 1) / TILE_SIZE), tiles_y = int((height + TILE_SIZE - 1) / TILE_SIZE);
    const int64_t n_tiles = int64_t(tiles_x) * tiles_y;
    auto i64 = center.options().dtype(torch::kInt64);
    auto i32 = center.options().dtype(torch::kInt32);

    auto counts = torch::zeros({n}, i64);
    auto rects = torch::empty({n, 4}, i32);
    if (n > 0) {
        count_tiles_kernel<<<blocks_for(n), LINEAR_THREADS, 0, stream>>>(
            n, box.data_ptr<double>(), visible.data_ptr<bool>(), int(width), int(height), rects.data_ptr<int32_t>(),
            counts.data_ptr<int64_t>());
        R2D_LAUNCH_CHECK();
    }
    auto ends = counts.cumsum(0);
    const int64_t p = n > 0 ? ends[n - 1].item<int64_t>() : 0;
    TORCH_CHECK(p < (int64_t(1) << 31), "rasterizer_cuda: too many (tile, splat) pairs: ", p);
    auto keys_in = torch::empty({p}, i64);
    auto ids_in = torch::empty({p}, i32);
    auto keys_out = torch::empty({p}, i64);
    auto sorted = torch::empty({p}, i32);
    auto ranges = torch::zeros({n_tiles, 2}, i32);
    if (p > 0) {
        duplicate_kernel<<<blocks_for(n), LINEAR_THREADS, 0, stream>>>(
            n, rects.data_ptr<int32_t>(), ends.data_ptr<int64_t>(), counts.data_ptr<int64_t>(), depth.data_ptr<float>(),
            tiles_x, reinterpret_cast<uint64_t*>(keys_in.data_ptr<int64_t>()), ids_in.data_ptr<int32_t>());
        R2D_LAUNCH_CHECK();
        int tile_bits = 1;
        while ((int64_t(1) << tile_bits) < n_tiles) ++tile_bits;
        const auto* kin = reinterpret_cast<const uint64_t*>(keys_in.data_ptr<int64_t>());
        auto* kout = reinterpret_cast<uint64_t*>(keys_out.data_ptr<int64_t>());
        size_t temp_bytes = 0;
        R2D_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(nullptr, temp_bytes, kin, kout, ids_in.data_ptr<int32_t>(),
                                                       sorted.data_ptr<int32_t>(), p, 0, 32 + tile_bits, stream));
        auto temp = torch::empty({int64_t(temp_bytes)}, center.options().dtype(torch::kUInt8));
        R2D_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(temp.data_ptr(), temp_bytes, kin, kout,
                                                       ids_in.data_ptr<int32_t>(), sorted.data_ptr<int32_t>(), p, 0,
                                                       32 + tile_bits, stream));
        tile_ranges_kernel<<<blocks_for(p), LINEAR_THREADS, 0, stream>>>(
            p, reinterpret_cast<const uint64_t*>(keys_out.data_ptr<int64_t>()), ranges.data_ptr<int32_t>());
        R2D_LAUNCH_CHECK();
    }
    auto image = torch::empty({height, width, nf + 4}, feats.options());
    auto aux = torch::empty({height, width, AUX_CHANNELS}, feats.options());
    auto last = torch::empty({height, width}, i32);
    auto median_pos = torch::empty({height, width}, i32);
    if (poison) {
        image.fill_(std::numeric_limits<float>::quiet_NaN());
        aux.fill_(std::numeric_limits<float>::quiet_NaN());
        last.fill_(std::numeric_limits<int32_t>::min());
        median_pos.fill_(std::numeric_limits<int32_t>::min());
    }
    if (layer_tolerance > 0) {
        const LayerSpec<float> spec{float(1.0 + layer_tolerance), float(1.0 - layer_tolerance), median_anchor};
        auto launch = R2D_PICK(forward_layered_kernel, kind, nf);
        launch<<<int(n_tiles), BLOCK, 0, stream>>>(
            sorted.data_ptr<int32_t>(), ranges.data_ptr<int32_t>(), tiles_x, center.data_ptr<float>(),
            opacity.data_ptr<float>(), params.data_ptr<float>(), feats.data_ptr<float>(), nf, int(width), int(height),
            float(near), float(far), spec, image.data_ptr<float>(), aux.data_ptr<float>(),
            last.data_ptr<int32_t>(), median_pos.data_ptr<int32_t>());
    } else {
        auto launch = R2D_PICK(forward_kernel, kind, nf);
        launch<<<int(n_tiles), BLOCK, 0, stream>>>(
            sorted.data_ptr<int32_t>(), ranges.data_ptr<int32_t>(), tiles_x, center.data_ptr<float>(),
            opacity.data_ptr<float>(), params.data_ptr<float>(), feats.data_ptr<float>(), nf, int(width), int(height),
            float(near), float(far), image.data_ptr<float>(), aux.data_ptr<float>(), last.data_ptr<int32_t>(),
            median_pos.data_ptr<int32_t>());
    }
    R2D_LAUNCH_CHECK();
    auto meta = torch::tensor({int64_t(tiles_x), int64_t(tiles_y), int64_t(TILE_SIZE)}, torch::kInt64);
    return {image, aux, last, median_pos, sorted, ranges, counts > 0, meta};
}

std::vector<torch::Tensor> rasterize_backward(torch::Tensor center, torch::Tensor opacity, torch::Tensor params,
                                              torch::Tensor feats, int64_t kind, int64_t width, int64_t height,
                                              double near, double far, torch::Tensor image, torch::Tensor aux,
                                              torch::Tensor last, torch::Tensor median_pos, torch::Tensor sorted_ids,
                                              torch::Tensor ranges, torch::Tensor meta, torch::Tensor grad_image,
                                              double layer_tolerance, bool median_anchor, bool planes) {
    check_inputs(center, opacity, params, feats, kind);
    const int64_t n_in = params.size(0), channels = feats.size(1) + 4;
    check_tensor(opacity, center, "opacities", torch::kFloat32, {n_in});
    check_tensor(params, center, "pair_params", torch::kFloat32, {n_in, params.size(1)});
    check_tensor(feats, center, "feats", torch::kFloat32, {n_in, feats.size(1)});
    check_tensor(image, center, "image", torch::kFloat32, {height, width, channels});
    check_tensor(aux, center, "aux", torch::kFloat32, {height, width, AUX_CHANNELS});
    check_tensor(last, center, "last", torch::kInt32, {height, width});
    check_tensor(median_pos, center, "median_pos", torch::kInt32, {height, width});
    check_tensor(grad_image, center, "grad_image", torch::kFloat32, {height, width, channels});
    TORCH_CHECK(sorted_ids.dim() == 1, "rasterizer_cuda: sorted_ids must be 1-D");
    check_tensor(sorted_ids, center, "sorted_ids", torch::kInt32, {sorted_ids.size(0)});
    TORCH_CHECK(meta.numel() == 3 && meta.scalar_type() == torch::kInt64 && meta.device().is_cpu(),
                "rasterizer_cuda: meta must be the forward's [tiles_x, tiles_y, tile] CPU tensor");
    TORCH_CHECK(image.is_contiguous() && aux.is_contiguous() && last.is_contiguous() && median_pos.is_contiguous() &&
                    sorted_ids.is_contiguous() && ranges.is_contiguous(),
                "rasterizer_cuda: the forward's buffers must be contiguous");
    const c10::cuda::CUDAGuard guard(center.device());
    cudaStream_t stream = c10::cuda::getCurrentCUDAStream();
    center = center.contiguous();
    opacity = opacity.contiguous();
    params = params.contiguous();
    feats = feats.contiguous();
    grad_image = grad_image.contiguous();
    const int nf = int(feats.size(1));
    TORCH_CHECK(grad_image.sizes() == image.sizes(), "rasterizer_cuda: grad_image has the wrong shape");
    const int64_t* m = meta.data_ptr<int64_t>();
    const int tiles_x = int(m[0]), tiles_y = int(m[1]);
    check_tensor(ranges, center, "ranges", torch::kInt32, {int64_t(tiles_x) * tiles_y, 2});
    auto g_center = torch::zeros_like(center);
    auto g_opacity = torch::zeros_like(opacity);
    auto g_params = torch::zeros_like(params);
    auto g_feats = torch::zeros_like(feats);
    TORCH_CHECK(!planes || kind == 0, "rasterizer_cuda: screen planes are for surfels");
    auto g_planes = torch::zeros({planes ? n_in : int64_t(0), int64_t(PLANE_PARAMS)}, center.options());
    float* g_planes_ptr = planes ? g_planes.data_ptr<float>() : nullptr;
    if (layer_tolerance > 0) {
        const LayerSpec<float> spec{float(1.0 + layer_tolerance), float(1.0 - layer_tolerance), median_anchor};
        auto launch = R2D_PICK(backward_layered_kernel, kind, nf);
        launch<<<tiles_x * tiles_y, BLOCK, 0, stream>>>(
            sorted_ids.data_ptr<int32_t>(), ranges.data_ptr<int32_t>(), tiles_x, center.data_ptr<float>(),
            opacity.data_ptr<float>(), params.data_ptr<float>(), feats.data_ptr<float>(), nf, int(width), int(height),
            float(near), float(far), spec, grad_image.data_ptr<float>(),
            g_center.data_ptr<float>(), g_opacity.data_ptr<float>(), g_params.data_ptr<float>(),
            g_feats.data_ptr<float>(), g_planes_ptr);
        R2D_LAUNCH_CHECK();
        return {g_center, g_opacity, g_params, g_feats, g_planes};
    }
    auto launch = R2D_PICK(backward_kernel, kind, nf);
    launch<<<tiles_x * tiles_y, BLOCK, 0, stream>>>(
        sorted_ids.data_ptr<int32_t>(), ranges.data_ptr<int32_t>(), tiles_x, center.data_ptr<float>(),
        opacity.data_ptr<float>(), params.data_ptr<float>(), feats.data_ptr<float>(), nf, int(width), int(height),
        float(near), float(far), image.data_ptr<float>(), aux.data_ptr<float>(), last.data_ptr<int32_t>(),
        median_pos.data_ptr<int32_t>(), grad_image.data_ptr<float>(), g_center.data_ptr<float>(),
        g_opacity.data_ptr<float>(), g_params.data_ptr<float>(), g_feats.data_ptr<float>(), g_planes_ptr);
    R2D_LAUNCH_CHECK();
    return {g_center, g_opacity, g_params, g_feats, g_planes};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
    m.def("rasterize_forward", &rasterize_forward, "tile rasterizer forward (CUDA)");
    m.def("rasterize_backward", &rasterize_backward, "tile rasterizer backward (CUDA)");
    m.def("preprocess_forward", &preprocess_forward, "fused per-splat preprocessing (CUDA)");
    m.def("preprocess_backward", &preprocess_backward, "its backward (CUDA)");
}

// Per-splat and per-(splat, pixel) math of the tile rasterizer, shared by the CUDA kernels
// (rasterize_cuda.cu) and the host build (rasterize_host.cpp). Each function has a twin of the same
// name in rasterizer_cuda/reference/*.py; read one against the other.
#pragma once

#include <cmath>
#include <cstdint>

#ifdef __CUDACC__
#define R2D_HD __host__ __device__ __forceinline__
#else
#define R2D_HD inline
#endif

namespace r2d {

// common.py
constexpr double ALPHA_THRESHOLD = 1.0 / 255.0;  // a splat with alpha below this is skipped at a pixel
constexpr double MAX_ALPHA = 0.99;               // alpha = min(MAX_ALPHA, opacity * G)
constexpr double TRANSMITTANCE_THRESHOLD = 1e-4; // stop before the splat that would push T below this
constexpr double MEDIAN_TRANSMITTANCE = 0.5;     // median depth: last splat composited while T > 0.5
constexpr int MAX_FEATURES = 16;                 // per-splat features (colour channels + 3 normal)
constexpr int SMALL_FEATURES = 8;                // the CUDA kernels' register arrays: 8 slots when nf <= 8, else 16
constexpr int SURFEL_PARAMS = 13;                // per-splat pair parameters (surfel: A, B, C, T_w, filter offset)
constexpr int GAUSSIAN_PARAMS = 4;
constexpr int PLANE_PARAMS = 9;                 // A, B, C of the surfel pair parameters (screen_planes)
constexpr int TILE_SIZE = 16;                    // CUDA block = one 16x16 tile

enum class Kind : int { Surfel = 0, Gaussian = 1 };

// Fast intrinsics in the CUDA kernels' float32 pair loops (exp to ~2 ulp, reciprocal to ~1 ulp);
// exact functions on the host and in double.
#ifdef __CUDA_ARCH__
R2D_HD float r_exp(float x) { return __expf(x); }
R2D_HD float r_rcp(float x) { return __fdividef(1.0f, x); }
#else
R2D_HD float r_exp(float x) { return expf(x); }
R2D_HD float r_rcp(float x) { return 1.0f / x; }
#endif
R2D_HD double r_exp(double x) { return exp(x); }
R2D_HD double r_rcp(double x) { return 1.0 / x; }
R2D_HD float r_log(float x) { return logf(x); }
R2D_HD double r_log(double x) { return log(x); }

// common.opacity_cutoff_sq: largest rho at which opacity * exp(-rho/2) still reaches ALPHA_THRESHOLD.
template <typename T> R2D_HD T opacity_cutoff_sq(T opacity) {
    const T o = opacity > T(1e-30) ? opacity : T(1e-30);
    return T(2) * r_log(o / T(ALPHA_THRESHOLD));
}

// common.ndc_depth: 2DGS's distortion depth m = far/(far-near) (1 - near/z).
template <typename T> R2D_HD T ndc_depth(T z, T near, T far) { return (far / (far - near)) * (T(1) - near * r_rcp(z)); }
template <typename T> R2D_HD T ndc_depth_dz(T z, T near, T far) {
    const T inv = r_rcp(z);
    return (far / (far - near)) * near * inv * inv;
}

// common.pixel_range: integer pixels [first, last] whose centres (i + 0.5) lie in [lo, hi], clamped
// to the image (first > last where the interval misses it). Clamped in floating point before the
// cast so that infinite bounds are well defined.
R2D_HD void pixel_range(double lo, double hi, int size, int& first, int& last) {
    double f = ceil(lo - 0.5), l = floor(hi - 0.5);
    f = f < 0.0 ? 0.0 : (f > size ? double(size) : f);
    l = l < -1.0 ? -1.0 : (l > size - 1 ? double(size - 1) : l);
    first = int(f);
    last = int(l);
}

// binning.bin_splats, per splat: the tile rectangle [tx0, tx1] x [ty0, ty1] its box touches;
// returns the number of tiles (0 when invisible or off screen).
R2D_HD int tile_rect(const double* box, bool visible, int width, int height, int tile_size, int rect[4]) {
    int c0, c1, r0, r1;
    pixel_range(box[0], box[1], width, c0, c1);
    pixel_range(box[2], box[3], height, r0, r1);
    if (!visible || c0 > c1 || r0 > r1) {
        rect[0] = rect[1] = rect[2] = rect[3] = 0;
        return 0;
    }
    rect[0] = c0 / tile_size;
    rect[1] = c1 / tile_size;
    rect[2] = r0 / tile_size;
    rect[3] = r1 / tile_size;
    return (rect[1] - rect[0] + 1) * (rect[3] - rect[2] + 1);
}

// Sort key of a (tile, splat) pair: tile in the high 32 bits, the float32 bit pattern of the
// (positive) centre depth in the low 32, so an unsigned radix sort orders by tile then depth.
R2D_HD uint64_t pair_key(int tile, float depth) {
    union { float f; uint32_t u; } bits;
    bits.f = depth;
    return (uint64_t(uint32_t(tile)) << 32) | uint64_t(bits.u);
}

// surfel_math.surfel_rho_depth: rho = min(u²+v², 2|d|² + offset) and the depth z at pixel offset
// (dx, dy); params = A, B, C, T_w, offset (p = A + dx B + dy C; (u, v) = p_xy / p_z; offset = the
// low-pass filter's -2 ln k of surfel_math.filter_offset, 0 for 2DGS's filter).
template <typename T> R2D_HD void surfel_rho_depth(const T* q, T dx, T dy, T& rho, T& z, bool& use3d) {
    const T px = q[0] + dx * q[3] + dy * q[6];
    const T py = q[1] + dx * q[4] + dy * q[7];
    const T pz = q[2] + dx * q[5] + dy * q[8];
    const T rho2d = T(2) * (dx * dx + dy * dy) + q[12];
    use3d = (px * px + py * py <= rho2d * pz * pz) && (pz != T(0));
    if (use3d) {
        const T inv = r_rcp(pz);
        const T u = px * inv, v = py * inv;
        rho = u * u + v * v;
        z = u * q[9] + v * q[10] + q[11];
    } else {
        rho = rho2d;
        z = q[11];
    }
}

// Vector-Jacobian product of surfel_rho_depth: adds dL/dparams to g_q and returns dL/d(dx, dy).
// `g_planes` (null = not wanted): the A, B, C part of dL/dparams is also added to it where 2DGS's
// filter (offset 0) would take the ray-splat branch, u²+v² <= 2|d|² (surfel_math.screen_planes:
// 2DGS's densification gradient whatever filter renders).
template <typename T>
R2D_HD void surfel_rho_depth_vjp(const T* q, T dx, T dy, bool use3d, T g_rho, T g_z, T* g_q, T& g_dx, T& g_dy,
                                 T* g_planes = nullptr) {
    if (!use3d) {
        g_q[11] += g_z;
        g_q[12] += g_rho;
        g_dx = T(4) * dx * g_rho;
        g_dy = T(4) * dy * g_rho;
        return;
    }
    const T px = q[0] + dx * q[3] + dy * q[6];
    const T py = q[1] + dx * q[4] + dy * q[7];
    const T pz = q[2] + dx * q[5] + dy * q[8];
    const T inv = r_rcp(pz);
    const T u = px * inv, v = py * inv;
    const T gu = T(2) * u * g_rho + q[9] * g_z;
    const T gv = T(2) * v * g_rho + q[10] * g_z;
    g_q[9] += u * g_z;
    g_q[10] += v * g_z;
    g_q[11] += g_z;
    const T gp[3] = {gu * inv, gv * inv, -(gu * u + gv * v) * inv};
#pragma unroll
    for (int k = 0; k < 3; ++k) {
        g_q[k] += gp[k];
        g_q[3 + k] += dx * gp[k];
        g_q[6 + k] += dy * gp[k];
    }
    if (g_planes != nullptr && px * px + py * py <= T(2) * (dx * dx + dy * dy) * pz * pz) {
#pragma unroll
        for (int k = 0; k < 3; ++k) {
            g_planes[k] += gp[k];
            g_planes[3 + k] += dx * gp[k];
            g_planes[6 + k] += dy * gp[k];
        }
    }
    g_dx = gp[0] * q[3] + gp[1] * q[4] + gp[2] * q[5];
    g_dy = gp[0] * q[6] + gp[1] * q[7] + gp[2] * q[8];
}

// gaussian_math.gaussian_rho_depth: rho = dᵀ Σ⁻¹ d with the conic (a, b, c); z = the centre depth.
template <typename T> R2D_HD void gaussian_rho_depth(const T* q, T dx, T dy, T& rho, T& z) {
    rho = q[0] * dx * dx + T(2) * q[1] * dx * dy + q[2] * dy * dy;
    z = q[3];
}

template <typename T>
R2D_HD void gaussian_rho_depth_vjp(const T* q, T dx, T dy, T g_rho, T g_z, T* g_q, T& g_dx, T& g_dy) {
    g_q[0] += dx * dx * g_rho;
    g_q[1] += T(2) * dx * dy * g_rho;
    g_q[2] += dy * dy * g_rho;
    g_q[3] += g_z;
    g_dx = (T(2) * q[0] * dx + T(2) * q[1] * dy) * g_rho;
    g_dy = (T(2) * q[1] * dx + T(2) * q[2] * dy) * g_rho;
}

// One (splat, pixel) evaluation: rho and depth by kind.
template <Kind K, typename T> R2D_HD void rho_depth(const T* q, T dx, T dy, T& rho, T& z, bool& use3d) {
    if constexpr (K == Kind::Surfel) {
        surfel_rho_depth(q, dx, dy, rho, z, use3d);
    } else {
        gaussian_rho_depth(q, dx, dy, rho, z);
        use3d = false;
    }
}

template <Kind K, typename T>
R2D_HD void rho_depth_vjp(const T* q, T dx, T dy, bool use3d, T g_rho, T g_z, T* g_q, T& g_dx, T& g_dy,
                          T* g_planes = nullptr) {
    if constexpr (K == Kind::Surfel) {
        surfel_rho_depth_vjp(q, dx, dy, use3d, g_rho, g_z, g_q, g_dx, g_dy, g_planes);
    } else {
        gaussian_rho_depth_vjp(q, dx, dy, g_rho, g_z, g_q, g_dx, g_dy);
    }
}

// composite.splat_alpha: alpha = min(MAX_ALPHA, o exp(-rho/2)), 0 where rho is beyond the cutoff,
// z is in front of the near plane or the alpha is below ALPHA_THRESHOLD. `raw` = o exp(-rho/2) and
// `clamped` tell the vjp where the gradient flows.
template <typename T> R2D_HD T splat_alpha(T rho, T z, T opacity, T cutoff_sq, T near, T& raw, bool& clamped) {
    clamped = false;
    raw = T(0);
    if (!(rho <= cutoff_sq && z > near)) return T(0);
    raw = opacity * r_exp(T(-0.5) * rho);
    if (raw < T(ALPHA_THRESHOLD)) return T(0);
    clamped = !(raw < T(MAX_ALPHA));
    return clamped ? T(MAX_ALPHA) : raw;
}

// dL/dopacity and dL/drho of a non-zero alpha (zero where it is clamped); exp(-rho/2) = raw / o
// (o >= raw >= ALPHA_THRESHOLD here).
template <typename T> R2D_HD void splat_alpha_vjp(T raw, T opacity, bool clamped, T g_alpha, T& g_opacity, T& g_rho) {
    if (clamped) {
        g_opacity = T(0);
        g_rho = T(0);
        return;
    }
    g_opacity = raw * r_rcp(opacity) * g_alpha;
    g_rho = T(-0.5) * raw * g_alpha;
}

// Per-pixel feature arrays have CAP slots known at compile time, of which the first nf are used;
// every loop over them runs to CAP with `if (k < nf)`, unrolled, so the CUDA kernels index them
// with constants and keep them in registers (a loop bounded by the runtime nf would put them in
// local memory). CAP = 0: no features (the sort-order state of the layered compositing).
template <int CAP> constexpr int slots() { return CAP > 0 ? CAP : 1; }

// composite.composite, one pixel: the running state of front-to-back compositing.
template <typename T, int CAP> struct PixelState {
    T transmittance;           // T before the next splat
    T feat[slots<CAP>()];      // sum w f
    T acc, depth_sum;          // A = sum w, D = sum w z
    T m1, m2;                  // sum w m', sum w m'² with m' = m - m_shift (distortion moments)
    T m_shift;                 // m of the first composited splat: the distortion is invariant to a
                               // shift of m, and centred moments avoid float32 cancellation
    T distortion;              // sum_i w_i (m_i² A_{i-1} + M2_{i-1} - 2 m_i M1_{i-1})
    T median;                  // z of the last splat composited while T > 0.5
    int32_t last;              // list position of the last composited splat, -1 = none
    int32_t median_pos;        // list position of the median splat, -1 = none
    bool done;                 // compositing stopped (or the pixel is outside the image)
};

template <typename T, int CAP> R2D_HD void pixel_init(PixelState<T, CAP>& s, bool outside) {
    s.transmittance = T(1);
#pragma unroll
    for (int k = 0; k < slots<CAP>(); ++k) s.feat[k] = T(0);
    s.acc = s.depth_sum = s.m1 = s.m2 = s.distortion = s.median = s.m_shift = T(0);
    s.last = -1;
    s.median_pos = -1;
    s.done = outside;
}

// Adds one splat (alpha, z, features f[nf]) at list position `pos`; sets s.done (and adds nothing)
// when it would push T below TRANSMITTANCE_THRESHOLD.
template <typename T, int CAP>
R2D_HD void composite_step(PixelState<T, CAP>& s, T alpha, T z, const T* f, int nf, int32_t pos, T near, T far) {
    if (alpha <= T(0)) return;
    const T next = s.transmittance * (T(1) - alpha);
    if (next < T(TRANSMITTANCE_THRESHOLD)) {
        s.done = true;
        return;
    }
    const T w = alpha * s.transmittance;
#pragma unroll
    for (int k = 0; k < CAP; ++k)
        if (k < nf) s.feat[k] += w * f[k];
    if (s.transmittance > T(MEDIAN_TRANSMITTANCE)) {
        s.median = z;
        s.median_pos = pos;
    }
    const T m_abs = ndc_depth(z, near, far);
    if (s.last < 0) s.m_shift = m_abs;
    const T m = m_abs - s.m_shift;
    s.distortion += w * (m * m * s.acc + s.m2 - T(2) * m * s.m1);
    s.acc += w;
    s.depth_sum += w * z;
    s.m1 += w * m;
    s.m2 += w * m * m;
    s.transmittance = next;
    s.last = pos;
}

// Per-pixel record of the forward: outputs [nf + 4] (features, A, D, median, distortion) and
// aux [AUX_CHANNELS] (T_final, M1, M2, m_shift), what the backward starts from.
constexpr int AUX_CHANNELS = 4;

template <typename T, int CAP> R2D_HD void pixel_write(const PixelState<T, CAP>& s, int nf, T* out, T* aux) {
#pragma unroll
    for (int k = 0; k < CAP; ++k)
        if (k < nf) out[k] = s.feat[k];
    out[nf] = s.acc;
    out[nf + 1] = s.depth_sum;
    out[nf + 2] = s.median;
    out[nf + 3] = s.distortion;
    aux[0] = s.transmittance;
    aux[1] = s.m1;
    aux[2] = s.m2;
    aux[3] = s.m_shift;
}

// The backward pass of one pixel, back to front. Holds the output gradients, the forward totals and
// the running "behind" sum S = sum_{k after} c_k w_k.
template <typename T, int CAP> struct PixelGrad {
    T g_feat[slots<CAP>()];
    T g_acc, g_depth, g_median, g_distortion;
    T acc, m1, m2;         // forward totals A, M1, M2 (moments of m - m_shift)
    T m_shift;             // the forward's shift of m (no gradient: the distortion does not depend on it)
    T transmittance;       // T after the splat being visited (T_final at the start)
    T behind;              // S
    int32_t median_pos;
};

// The backward state of one pixel from its output gradients `grad` [nf + 4], the forward's `out`
// [nf + 4] and `aux` [AUX_CHANNELS] of that pixel.
template <typename T, int CAP>
R2D_HD void pixel_grad_init(PixelGrad<T, CAP>& g, const T* grad, const T* out, const T* aux, int nf,
                            int32_t median_pos) {
#pragma unroll
    for (int k = 0; k < slots<CAP>(); ++k) g.g_feat[k] = k < CAP && k < nf ? grad[k] : T(0);
    g.g_acc = grad[nf];
    g.g_depth = grad[nf + 1];
    g.g_median = grad[nf + 2];
    g.g_distortion = grad[nf + 3];
    g.acc = out[nf];
    g.transmittance = aux[0];
    g.m1 = aux[1];
    g.m2 = aux[2];
    g.m_shift = aux[3];
    g.behind = T(0);
    g.median_pos = median_pos;
}

// The backward state of the median and distortion alone (feature, A and D gradients zero) from the
// forward state itself: the sort-order part of the layered compositing, whose features, A and D
// the layers replace.
template <typename T, int CAP>
R2D_HD void sort_grad_init(PixelGrad<T, CAP>& g, const PixelState<T, CAP>& s, T g_median, T g_distortion) {
#pragma unroll
    for (int k = 0; k < slots<CAP>(); ++k) g.g_feat[k] = T(0);
    g.g_acc = g.g_depth = T(0);
    g.g_median = g_median;
    g.g_distortion = g_distortion;
    g.acc = s.acc;
    g.transmittance = s.transmittance;
    g.m1 = s.m1;
    g.m2 = s.m2;
    g.m_shift = s.m_shift;
    g.behind = T(0);
    g.median_pos = s.median_pos;
}

// dL/dalpha, dL/dz and dL/df (into g_f[CAP]) of the composited splat at `pos` with (alpha, z, f).
// Implements w_i = alpha_i T_i: dL/dw_i = c_i = gF·f_i + gA + gD z_i + gDist (m_i² A - 2 m_i M1 + M2),
// dL/dalpha_i = T_i c_i - S / (1 - alpha_i), dL/dz_i = w_i gD + 2 w_i (m_i A - M1) gDist dm/dz (+ gMed).
template <typename T, int CAP>
R2D_HD void composite_step_vjp(PixelGrad<T, CAP>& g, T alpha, T z, const T* f, int nf, int32_t pos, T near, T far,
                               T& g_alpha, T& g_z, T* g_f) {
    const T inv_one_minus = r_rcp(T(1) - alpha);
    const T t_before = g.transmittance * inv_one_minus;
    const T w = alpha * t_before;
    const T m = ndc_depth(z, near, far) - g.m_shift;
    T c = g.g_acc + g.g_depth * z + g.g_distortion * (m * m * g.acc - T(2) * m * g.m1 + g.m2);
#pragma unroll
    for (int k = 0; k < CAP; ++k) {
        if (k < nf) {
            c += g.g_feat[k] * f[k];
            g_f[k] = w * g.g_feat[k];
        }
    }
    g_alpha = t_before * c - g.behind * inv_one_minus;
    g_z = w * g.g_depth + T(2) * w * (m * g.acc - g.m1) * g.g_distortion * ndc_depth_dz(z, near, far);
    if (pos == g.median_pos) g_z += g.g_median;
    g.behind += c * w;
    g.transmittance = t_before;
}


// composite.layer_masks, pass 1 of the layered compositing: the pixel's nearest hit depth (beside the
// sort-order state, whose median splat is the other anchor).
template <typename T> R2D_HD void nearest_step(T& nearest, T alpha, T z) {
    if (alpha > T(0) && z < nearest) nearest = z;
}

// The layered compositing's settings (composite.layer_masks): a pixel's layer is the hit splats with
// lo <= z <= hi around its anchor, hi = anchor * front_scale (1 + tolerance, rounded to T as the
// reference's scalar). `median` = false: the anchor is the nearest hit and lo = 0 (every hit in front
// of hi); true: the anchor is the sort-order median splat's depth and lo = anchor * pre_scale
// (1 - tolerance), the hits in front of lo are composited in sort order in front of the layer.
template <typename T> struct LayerSpec {
    T front_scale;
    T pre_scale;
    bool median;
};
template <typename T> struct LayerBand {
    T lo, hi;
};

template <typename T, int CAP>
R2D_HD LayerBand<T> layer_band(const LayerSpec<T>& spec, T nearest, const PixelState<T, CAP>& s) {
    if (!spec.median || s.last < 0) return {T(0), nearest * spec.front_scale};
    return {s.median * spec.pre_scale, s.median * spec.front_scale};
}

// composite.composite_layered, one pixel: the sort-order compositing of the splats in front of the
// layer, the layer's alpha-weighted sums and the back's front-to-back compositing (pass 2, beside
// `composite_step`'s state for median and distortion).
template <typename T, int CAP> struct LayerState {
    T pre_transmittance;            // T of the splats in front of the layer before their next one
    T pre_feat[slots<CAP>()];       // sum_pre w f
    T pre_acc, pre_depth;           // sum_pre w, sum_pre w z
    int32_t pre_last;               // list position of the last composited splat in front, -1 = none
    bool pre_done;                  // those in front stopped at TRANSMITTANCE_THRESHOLD
    T front_sum;                    // S = sum_front alpha
    T front_feat[slots<CAP>()];     // sum_front alpha f
    T front_depth;                  // sum_front alpha z
    T front_clear;                  // prod_front (1 - alpha) = 1 - A_f
    T back_transmittance;           // T of the back layer before its next splat
    T back_feat[slots<CAP>()];      // sum_back w f
    T back_acc, back_depth;         // sum_back w, sum_back w z
    int32_t back_last;              // list position of the last composited back splat, -1 = none
    bool back_done;                 // the back layer stopped at TRANSMITTANCE_THRESHOLD
};

template <typename T, int CAP> R2D_HD void layer_init(LayerState<T, CAP>& l) {
    l.pre_acc = l.pre_depth = l.front_sum = l.front_depth = l.back_acc = l.back_depth = T(0);
#pragma unroll
    for (int k = 0; k < slots<CAP>(); ++k) l.pre_feat[k] = l.front_feat[k] = l.back_feat[k] = T(0);
    l.pre_transmittance = l.front_clear = l.back_transmittance = T(1);
    l.pre_last = l.back_last = -1;
    l.pre_done = l.back_done = false;
}

// One splat of a front-to-back compositing (the splats in front of the layer, or behind it).
template <typename T, int CAP>
R2D_HD void ordered_step(T& transmittance, T* feat, T& acc, T& depth, int32_t& last, bool& done, T alpha, T z,
                         const T* f, int nf, int32_t pos) {
    if (done) return;
    const T next = transmittance * (T(1) - alpha);
    if (next < T(TRANSMITTANCE_THRESHOLD)) {
        done = true;
        return;
    }
    const T w = alpha * transmittance;
#pragma unroll
    for (int k = 0; k < CAP; ++k)
        if (k < nf) feat[k] += w * f[k];
    acc += w;
    depth += w * z;
    transmittance = next;
    last = pos;
}

template <typename T, int CAP>
R2D_HD void layer_step(LayerState<T, CAP>& l, T alpha, T z, const T* f, int nf, const LayerBand<T>& band,
                       int32_t pos) {
    if (alpha <= T(0)) return;
    if (z < band.lo) {
        ordered_step<T, CAP>(l.pre_transmittance, l.pre_feat, l.pre_acc, l.pre_depth, l.pre_last, l.pre_done, alpha,
                             z, f, nf, pos);
        return;
    }
    if (z <= band.hi) {
        l.front_sum += alpha;
#pragma unroll
        for (int k = 0; k < CAP; ++k)
            if (k < nf) l.front_feat[k] += alpha * f[k];
        l.front_depth += alpha * z;
        l.front_clear *= T(1) - alpha;
        return;
    }
    ordered_step<T, CAP>(l.back_transmittance, l.back_feat, l.back_acc, l.back_depth, l.back_last, l.back_done, alpha,
                         z, f, nf, pos);
}

// Overwrites the features, A and D of a `pixel_write` output with the layered ones:
// O = O_pre + T_pre (A_f O_f + (1 - A_f) O_back) for the features, A and D.
template <typename T, int CAP> R2D_HD void layer_write(const LayerState<T, CAP>& l, int nf, T* out) {
    const T a_front = T(1) - l.front_clear;
    const T inv = l.front_sum > T(0) ? T(1) / l.front_sum : T(0);
    const T rest = l.pre_transmittance;
#pragma unroll
    for (int k = 0; k < CAP; ++k)
        if (k < nf) out[k] = l.pre_feat[k] + rest * (a_front * (l.front_feat[k] * inv) + l.front_clear * l.back_feat[k]);
    out[nf] = l.pre_acc + rest * (a_front + l.front_clear * l.back_acc);
    out[nf + 1] = l.pre_depth + rest * (a_front * (l.front_depth * inv) + l.front_clear * l.back_depth);
}

// The backward of the layered features, A and D of one pixel, from its `LayerState` and the output
// gradients g = (gF, gA, gD). With A_f = 1 - clear, F_f = sum a f / S, D_f = sum a z / S and the rest
// R = A_f O_f + clear O_back (its features, A and D) seen through T_pre:
// dL/dA_f = T_pre (gF·(F_f - F_b) + gA (1 - A_b) + gD (D_f - D_b)); a front splat gets
// dL/dalpha = dL/dA_f clear / (1 - alpha) + T_pre (A_f / S) (gF·(f - F_f) + gD (z - D_f)),
// dL/df = T_pre (A_f / S) alpha gF, dL/dz = T_pre (A_f / S) alpha gD; a back splat gets
// `composite_step_vjp`'s gradients of the back layer's weights with g scaled by T_pre clear; a splat
// in front of the layer gets them with g, and T_pre g·R behind its last splat.
template <typename T, int CAP> struct LayerGrad {
    T g_feat[slots<CAP>()];  // gF
    T g_acc, g_depth;        // gA, gD
    T rest;                  // T_pre, the scale of the layer's and the back's gradients
    T clear;                 // 1 - A_f
    T front_scale;           // A_f / S (0 without a front layer)
    T g_front_opacity;       // dL/dA_f / T_pre
    T g_feat_dot_front;      // gF·F_f
    T front_mean_depth;      // D_f
    T back_transmittance;    // T of the back layer after the splat being visited (its final T at the start)
    T behind;                // sum over the back splats after it of c w
    int32_t back_last;
    T pre_transmittance;     // the same for the splats in front of the layer
    T pre_behind;            // T_pre g·R + sum over the splats in front after it of c w
    int32_t pre_last;
};

// `grad` [nf + 4]: the pixel's output gradients, nullptr = all zero (a thread outside the image).
template <typename T, int CAP>
R2D_HD void layer_grad_init(LayerGrad<T, CAP>& g, const LayerState<T, CAP>& l, const T* grad, int nf) {
    const T inv = l.front_sum > T(0) ? T(1) / l.front_sum : T(0);
    const T a_front = T(1) - l.front_clear;
    g.rest = l.pre_transmittance;
    g.clear = l.front_clear;
    g.front_scale = a_front * inv;
    g.g_acc = grad ? grad[nf] : T(0);
    g.g_depth = grad ? grad[nf + 1] : T(0);
    g.front_mean_depth = l.front_depth * inv;
    T dot_front = T(0), dot_back = T(0);
#pragma unroll
    for (int k = 0; k < slots<CAP>(); ++k) {
        g.g_feat[k] = grad && k < CAP && k < nf ? grad[k] : T(0);
        if (k < CAP && k < nf) {
            dot_front += g.g_feat[k] * (l.front_feat[k] * inv);
            dot_back += g.g_feat[k] * l.back_feat[k];
        }
    }
    g.g_feat_dot_front = dot_front;
    g.g_front_opacity = dot_front - dot_back + g.g_acc * (T(1) - l.back_acc) +
                        g.g_depth * (g.front_mean_depth - l.back_depth);
    g.back_transmittance = l.back_transmittance;
    g.behind = T(0);
    g.back_last = l.back_last;
    const T rest_dot = a_front * (dot_front + g.g_acc + g.g_depth * g.front_mean_depth) +
                       l.front_clear * (dot_back + g.g_acc * l.back_acc + g.g_depth * l.back_depth);
    g.pre_transmittance = l.pre_transmittance;
    g.pre_behind = l.pre_transmittance * rest_dot;
    g.pre_last = l.pre_last;
}

// `composite_step_vjp` for one splat of a front-to-back compositing inside the layered one, with the
// output gradients scaled by `scale`; visited back to front (updates the running T and behind sum).
template <typename T, int CAP>
R2D_HD void ordered_step_vjp(const LayerGrad<T, CAP>& g, T scale, T& transmittance, T& behind, T alpha, T z,
                             const T* f, int nf, T& g_alpha, T& g_z, T* g_f) {
    const T inv_one_minus = r_rcp(T(1) - alpha);
    const T t_before = transmittance * inv_one_minus;
    const T w = alpha * t_before;
    T c = g.g_acc + g.g_depth * z;
#pragma unroll
    for (int k = 0; k < CAP; ++k) {
        if (k < nf) {
            c += g.g_feat[k] * f[k];
            g_f[k] = scale * w * g.g_feat[k];
        }
    }
    c *= scale;
    g_alpha = t_before * c - behind * inv_one_minus;
    g_z = scale * w * g.g_depth;
    behind += c * w;
    transmittance = t_before;
}

// dL/dalpha, dL/dz and dL/df (into g_f[CAP]) of the splat at `pos` through the layered features, A
// and D; splats visited back to front (the running states of the splats in front of the layer and
// behind it need that order). Returns false (all gradients zero) for a splat that is in none of the
// composites.
template <typename T, int CAP>
R2D_HD bool layer_step_vjp(LayerGrad<T, CAP>& g, T alpha, T z, const T* f, int nf, const LayerBand<T>& band,
                           int32_t pos, T& g_alpha, T& g_z, T* g_f) {
    g_alpha = g_z = T(0);
#pragma unroll
    for (int k = 0; k < CAP; ++k) g_f[k] = T(0);
    if (alpha <= T(0)) return false;
    if (z < band.lo) {
        if (pos > g.pre_last) return false;
        ordered_step_vjp(g, T(1), g.pre_transmittance, g.pre_behind, alpha, z, f, nf, g_alpha, g_z, g_f);
        return true;
    }
    if (z <= band.hi) {
        T dot = T(0);
#pragma unroll
        for (int k = 0; k < CAP; ++k) {
            if (k < nf) {
                dot += g.g_feat[k] * f[k];
                g_f[k] = g.rest * g.front_scale * alpha * g.g_feat[k];
            }
        }
        g_alpha = g.rest * (g.g_front_opacity * g.clear * r_rcp(T(1) - alpha) +
                            g.front_scale * (dot - g.g_feat_dot_front + g.g_depth * (z - g.front_mean_depth)));
        g_z = g.rest * g.front_scale * alpha * g.g_depth;
        return true;
    }
    if (pos > g.back_last) return false;
    ordered_step_vjp(g, g.rest * g.clear, g.back_transmittance, g.behind, alpha, z, f, nf, g_alpha, g_z, g_f);
    return true;
}

}  // namespace r2d

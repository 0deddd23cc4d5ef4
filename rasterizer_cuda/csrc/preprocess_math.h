// Per-splat preprocessing of the tile rasterizer, fused: projection, screen bounds, depth keys,
// colours (SH) and normals of one splat, and the vector-Jacobian products of the differentiable
// part. Shared by the CUDA kernels (one thread per splat) and the host build (a loop). Each function
// has a twin of the same name in rasterizer_cuda/reference/{surfel_math,gaussian_math,common}.py;
// the reference's autograd is what the *_vjp functions are tested against (tests/test_rasterizer_host.py).
// Matrices are row-major 3x3 arrays m[3 * row + col]. The camera (viewmat, K) gets no gradient.
#pragma once

#include "rasterize_math.h"

namespace r2d {

// common.py
constexpr double SH_C0 = 0.28209479177387814;
constexpr double SH_C1 = 0.4886025119029199;
constexpr double SH_C2_0 = 1.0925484305920792;
constexpr double SH_C2_1 = -1.0925484305920792;
constexpr double SH_C2_2 = 0.31539156525252005;
constexpr double SH_C2_3 = -1.0925484305920792;
constexpr double SH_C2_4 = 0.5462742152960396;
constexpr double SH_C3_0 = -0.5900435899266435;
constexpr double SH_C3_1 = 2.890611442640554;
constexpr double SH_C3_2 = -0.4570457994644658;
constexpr double SH_C3_3 = 0.3731763325901154;
constexpr double SH_C3_4 = -0.4570457994644658;
constexpr double SH_C3_5 = 1.445305721320277;
constexpr double SH_C3_6 = -0.5900435899266435;
constexpr int MAX_SH_COEFFS = 16;

// surfel_math.py
constexpr double FILTER_VARIANCE = 0.5;
constexpr double MIN_FOOTPRINT = 1e-10;
constexpr double NO_FILTER_OFFSET = 1e4;
enum class Lowpass : int { TwoDGS = 0, Coverage = 1, None = 2 };

R2D_HD float r_sqrt(float x) { return sqrtf(x); }
R2D_HD double r_sqrt(double x) { return sqrt(x); }

// The camera of a world-to-camera `viewmat` [4,4] and intrinsics K [3,3] (row-major).
template <typename T> struct View {
    T R[9], t[3], K[9];
    T cam[3];  // common.camera_center: -Rᵀ t
};

template <typename T> R2D_HD View<T> load_view(const T* viewmat, const T* K) {
    View<T> v;
    for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) {
            v.R[3 * r + c] = viewmat[4 * r + c];
            v.K[3 * r + c] = K[3 * r + c];
        }
        v.t[r] = viewmat[4 * r + 3];
    }
    for (int c = 0; c < 3; ++c) v.cam[c] = -(v.R[c] * v.t[0] + v.R[3 + c] * v.t[1] + v.R[6 + c] * v.t[2]);
    return v;
}

template <typename T> R2D_HD void world_to_camera(const View<T>& v, const T* p, T* out) {
    for (int r = 0; r < 3; ++r) out[r] = v.R[3 * r] * p[0] + v.R[3 * r + 1] * p[1] + v.R[3 * r + 2] * p[2] + v.t[r];
}

// common.quat_to_rotmat: R (row-major) of the normalised quaternion (w, x, y, z).
template <typename T> R2D_HD void quat_to_rotmat(const T* quat, T* R) {
    const T inv = T(1) / r_sqrt(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]);
    const T w = quat[0] * inv, x = quat[1] * inv, y = quat[2] * inv, z = quat[3] * inv;
    R[0] = T(1) - T(2) * (y * y + z * z);
    R[1] = T(2) * (x * y - w * z);
    R[2] = T(2) * (x * z + w * y);
    R[3] = T(2) * (x * y + w * z);
    R[4] = T(1) - T(2) * (x * x + z * z);
    R[5] = T(2) * (y * z - w * x);
    R[6] = T(2) * (x * z - w * y);
    R[7] = T(2) * (y * z + w * x);
    R[8] = T(1) - T(2) * (x * x + y * y);
}

// dL/dquat (added to g_quat) of dL/dR, through the normalisation.
template <typename T> R2D_HD void quat_to_rotmat_vjp(const T* quat, const T* g, T* g_quat) {
    const T norm = r_sqrt(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]);
    const T inv = T(1) / norm;
    const T w = quat[0] * inv, x = quat[1] * inv, y = quat[2] * inv, z = quat[3] * inv;
    const T gw = T(2) * (-z * g[1] + y * g[2] + z * g[3] - x * g[5] - y * g[6] + x * g[7]);
    const T gx = T(2) * (y * g[1] + z * g[2] + y * g[3] - T(2) * x * g[4] - w * g[5] + z * g[6] + w * g[7] -
                         T(2) * x * g[8]);
    const T gy = T(2) * (-T(2) * y * g[0] + x * g[1] + w * g[2] + x * g[3] + z * g[5] - w * g[6] + z * g[7] -
                         T(2) * y * g[8]);
    const T gz = T(2) * (-T(2) * z * g[0] - w * g[1] + x * g[2] + w * g[3] - T(2) * z * g[4] + y * g[5] +
                         x * g[6] + y * g[7]);
    const T dot = w * gw + x * gx + y * gy + z * gz;
    g_quat[0] += (gw - w * dot) * inv;
    g_quat[1] += (gx - x * dot) * inv;
    g_quat[2] += (gy - y * dot) * inv;
    g_quat[3] += (gz - z * dot) * inv;
}

// The 16 real SH basis functions (3DGS's sign convention) along the unit direction d, up to `degree`.
template <typename T> R2D_HD void sh_basis(int degree, const T* d, T* b) {
    const T x = d[0], y = d[1], z = d[2];
    b[0] = T(SH_C0);
    if (degree < 1) return;
    b[1] = -T(SH_C1) * y;
    b[2] = T(SH_C1) * z;
    b[3] = -T(SH_C1) * x;
    if (degree < 2) return;
    const T xx = x * x, yy = y * y, zz = z * z;
    b[4] = T(SH_C2_0) * x * y;
    b[5] = T(SH_C2_1) * y * z;
    b[6] = T(SH_C2_2) * (T(2) * zz - xx - yy);
    b[7] = T(SH_C2_3) * x * z;
    b[8] = T(SH_C2_4) * (xx - yy);
    if (degree < 3) return;
    b[9] = T(SH_C3_0) * y * (T(3) * xx - yy);
    b[10] = T(SH_C3_1) * x * y * z;
    b[11] = T(SH_C3_2) * y * (T(4) * zz - xx - yy);
    b[12] = T(SH_C3_3) * z * (T(2) * zz - T(3) * xx - T(3) * yy);
    b[13] = T(SH_C3_4) * x * (T(4) * zz - xx - yy);
    b[14] = T(SH_C3_5) * z * (xx - yy);
    b[15] = T(SH_C3_6) * x * (xx - T(3) * yy);
}

// dL/dd (into g_d[3]) of dL/db for the basis of `degree`.
template <typename T> R2D_HD void sh_basis_vjp(int degree, const T* d, const T* gb, T* g_d) {
    const T x = d[0], y = d[1], z = d[2];
    T gx = T(0), gy = T(0), gz = T(0);
    if (degree >= 1) {
        gy -= T(SH_C1) * gb[1];
        gz += T(SH_C1) * gb[2];
        gx -= T(SH_C1) * gb[3];
    }
    if (degree >= 2) {
        gx += T(SH_C2_0) * y * gb[4];
        gy += T(SH_C2_0) * x * gb[4];
        gy += T(SH_C2_1) * z * gb[5];
        gz += T(SH_C2_1) * y * gb[5];
        gx -= T(2) * T(SH_C2_2) * x * gb[6];
        gy -= T(2) * T(SH_C2_2) * y * gb[6];
        gz += T(4) * T(SH_C2_2) * z * gb[6];
        gx += T(SH_C2_3) * z * gb[7];
        gz += T(SH_C2_3) * x * gb[7];
        gx += T(2) * T(SH_C2_4) * x * gb[8];
        gy -= T(2) * T(SH_C2_4) * y * gb[8];
    }
    if (degree >= 3) {
        const T xx = x * x, yy = y * y, zz = z * z;
        gx += T(SH_C3_0) * T(6) * x * y * gb[9];
        gy += T(SH_C3_0) * (T(3) * xx - T(3) * yy) * gb[9];
        gx += T(SH_C3_1) * y * z * gb[10];
        gy += T(SH_C3_1) * x * z * gb[10];
        gz += T(SH_C3_1) * x * y * gb[10];
        gx -= T(SH_C3_2) * T(2) * x * y * gb[11];
        gy += T(SH_C3_2) * (T(4) * zz - xx - T(3) * yy) * gb[11];
        gz += T(SH_C3_2) * T(8) * y * z * gb[11];
        gx -= T(SH_C3_3) * T(6) * x * z * gb[12];
        gy -= T(SH_C3_3) * T(6) * y * z * gb[12];
        gz += T(SH_C3_3) * (T(6) * zz - T(3) * xx - T(3) * yy) * gb[12];
        gx += T(SH_C3_4) * (T(4) * zz - T(3) * xx - yy) * gb[13];
        gy -= T(SH_C3_4) * T(2) * x * y * gb[13];
        gz += T(SH_C3_4) * T(8) * x * z * gb[13];
        gx += T(SH_C3_5) * T(2) * x * z * gb[14];
        gy -= T(SH_C3_5) * T(2) * y * z * gb[14];
        gz += T(SH_C3_5) * (xx - yy) * gb[14];
        gx += T(SH_C3_6) * (T(3) * xx - T(3) * yy) * gb[15];
        gy -= T(SH_C3_6) * T(6) * x * y * gb[15];
    }
    g_d[0] = gx;
    g_d[1] = gy;
    g_d[2] = gz;
}

// Colour source of a splat: SH coefficients [n_coeffs, 3] with `degree` >= 0, or `channels`
// precomputed colours (degree < 0).
struct ColorLayout {
    int degree, n_coeffs, channels;
};

// The unit view direction (mean - camera centre) / max(|.|, 1e-12) and the norm it was divided by.
template <typename T> R2D_HD T view_direction(const View<T>& v, const T* mean, T* d) {
    for (int k = 0; k < 3; ++k) d[k] = mean[k] - v.cam[k];
    T norm = r_sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    norm = norm > T(1e-12) ? norm : T(1e-12);
    for (int k = 0; k < 3; ++k) d[k] /= norm;
    return norm;
}

// common.splat_colors: relu(SH(d) + 0.5) towards the camera, or the precomputed colours.
template <typename T> R2D_HD void splat_colors(const View<T>& v, const T* mean, const T* colors, ColorLayout c, T* rgb) {
    if (c.degree < 0) {
        for (int k = 0; k < c.channels; ++k) rgb[k] = colors[k];
        return;
    }
    T d[3], b[MAX_SH_COEFFS];
    view_direction(v, mean, d);
    sh_basis(c.degree, d, b);
    const int used = (c.degree + 1) * (c.degree + 1);
    for (int ch = 0; ch < 3; ++ch) {
        T sum = T(0);
#pragma unroll
        for (int k = 0; k < MAX_SH_COEFFS; ++k)  // constant indices: b stays in registers
            if (k < used) sum += b[k] * colors[3 * k + ch];
        const T value = sum + T(0.5);
        rgb[ch] = value > T(0) ? value : T(0);
    }
}

// dL/dcolors (into g_colors, same layout) and dL/dmean (added to g_mean) of dL/drgb.
template <typename T>
R2D_HD void splat_colors_vjp(const View<T>& v, const T* mean, const T* colors, ColorLayout c, const T* g_rgb,
                             T* g_colors, T* g_mean) {
    if (c.degree < 0) {
        for (int k = 0; k < c.channels; ++k) g_colors[k] = g_rgb[k];
        return;
    }
    T d[3], b[MAX_SH_COEFFS], gb[MAX_SH_COEFFS];
    const T norm = view_direction(v, mean, d);
    sh_basis(c.degree, d, b);
    const int used = (c.degree + 1) * (c.degree + 1);
    T g_value[3];
    for (int ch = 0; ch < 3; ++ch) {
        T sum = T(0);
#pragma unroll
        for (int k = 0; k < MAX_SH_COEFFS; ++k)
            if (k < used) sum += b[k] * colors[3 * k + ch];
        g_value[ch] = sum + T(0.5) > T(0) ? g_rgb[ch] : T(0);
    }
#pragma unroll
    for (int k = 0; k < MAX_SH_COEFFS; ++k) {
        if (k < c.n_coeffs)
            for (int ch = 0; ch < 3; ++ch) g_colors[3 * k + ch] = k < used ? b[k] * g_value[ch] : T(0);
        gb[k] = k < used ? colors[3 * k] * g_value[0] + colors[3 * k + 1] * g_value[1] + colors[3 * k + 2] * g_value[2]
                         : T(0);
    }
    T g_d[3];
    sh_basis_vjp(c.degree, d, gb, g_d);
    if (norm > T(1e-12)) {  // d = p / |p|: dL/dp = (g - d (d·g)) / |p|
        const T dot = d[0] * g_d[0] + d[1] * g_d[1] + d[2] * g_d[2];
        for (int k = 0; k < 3; ++k) g_mean[k] += (g_d[k] - d[k] * dot) / norm;
    } else {
        for (int k = 0; k < 3; ++k) g_mean[k] += g_d[k] / norm;
    }
}

// surfel_math.facing_normal: the sign (+1, -1, 0) that turns the world normal n towards the camera
// (sign of -(mean - cam)·n, no gradient).
template <typename T> R2D_HD T facing_sign(const View<T>& v, const T* mean, const T* n) {
    const T cos = -((mean[0] - v.cam[0]) * n[0] + (mean[1] - v.cam[1]) * n[1] + (mean[2] - v.cam[2]) * n[2]);
    return cos > T(0) ? T(1) : (cos < T(0) ? T(-1) : T(0));
}

// surfel_math.surfel_transform: T = K [s_u R_cw t_u, s_v R_cw t_v, R_cw p + t] (rows T_u, T_v, T_w)
// and the surfel's rotation R (its third column is the world normal).
template <typename T>
R2D_HD void surfel_transform(const View<T>& v, const T* mean, const T* quat, const T* scale, T* Tm, T* R) {
    quat_to_rotmat(quat, R);
    T cols[9];
    T mc[3];
    world_to_camera(v, mean, mc);
    for (int r = 0; r < 3; ++r) {
        T tu = T(0), tv = T(0);
        for (int k = 0; k < 3; ++k) {
            tu += v.R[3 * r + k] * R[3 * k];
            tv += v.R[3 * r + k] * R[3 * k + 1];
        }
        cols[3 * r] = tu * scale[0];
        cols[3 * r + 1] = tv * scale[1];
        cols[3 * r + 2] = mc[r];
    }
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c)
            Tm[3 * r + c] = v.K[3 * r] * cols[c] + v.K[3 * r + 1] * cols[3 + c] + v.K[3 * r + 2] * cols[6 + c];
}

// dL/dmean, dL/dquat, dL/dscale (added) of dL/dT and dL/dR (g_R: the normal's gradient in column 2).
template <typename T>
R2D_HD void surfel_transform_vjp(const View<T>& v, const T* quat, const T* scale, const T* R, const T* g_T, T* g_R,
                                 T* g_mean, T* g_quat, T* g_scale) {
    T g_cols[9];  // Kᵀ g_T
    for (int k = 0; k < 3; ++k)
        for (int c = 0; c < 3; ++c)
            g_cols[3 * k + c] = v.K[k] * g_T[c] + v.K[3 + k] * g_T[3 + c] + v.K[6 + k] * g_T[6 + c];
    for (int j = 0; j < 3; ++j) {  // mean_c = R_cw p + t; tu_c = R_cw R[:,0] s_u; tv_c = R_cw R[:,1] s_v
        T gm = T(0), gu = T(0), gv = T(0);
        for (int r = 0; r < 3; ++r) {
            gm += v.R[3 * r + j] * g_cols[3 * r + 2];
            gu += v.R[3 * r + j] * g_cols[3 * r];
            gv += v.R[3 * r + j] * g_cols[3 * r + 1];
        }
        g_mean[j] += gm;
        g_R[3 * j] += gu * scale[0];
        g_R[3 * j + 1] += gv * scale[1];
        T ru = T(0), rv = T(0);  // (R_cw R[:,0])_j
        for (int k = 0; k < 3; ++k) {
            ru += v.R[3 * j + k] * R[3 * k];
            rv += v.R[3 * j + k] * R[3 * k + 1];
        }
        g_scale[0] += ru * g_cols[3 * j];
        g_scale[1] += rv * g_cols[3 * j + 1];
    }
    quat_to_rotmat_vjp(quat, g_R, g_quat);
}

// surfel_math.projected_center: (T_u.z, T_v.z) / T_w.z.
template <typename T> R2D_HD void projected_center(const T* Tm, T& xc, T& yc) {
    xc = Tm[2] / Tm[8];
    yc = Tm[5] / Tm[8];
}

template <typename T> R2D_HD void projected_center_vjp(const T* Tm, T g_xc, T g_yc, T* g_T) {
    const T inv = T(1) / Tm[8];
    g_T[2] += g_xc * inv;
    g_T[5] += g_yc * inv;
    g_T[8] -= (g_xc * Tm[2] + g_yc * Tm[5]) * inv * inv;
}

// surfel_math.filter_offset: the low-pass branch's exponent offset -2 ln k.
template <typename T> R2D_HD T filter_offset(const T* Tm, T xc, T yc, Lowpass mode) {
    if (mode == Lowpass::TwoDGS) return T(0);
    if (mode == Lowpass::None) return T(NO_FILTER_OFFSET);
    const T w = Tm[8];
    const T j00 = (Tm[0] - xc * Tm[6]) / w, j01 = (Tm[1] - xc * Tm[7]) / w;
    const T j10 = (Tm[3] - yc * Tm[6]) / w, j11 = (Tm[4] - yc * Tm[7]) / w;
    const T D = j00 * j11 - j01 * j10;
    const T det = D * D, trace = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11, s = T(FILTER_VARIANCE);
    return r_log(det + s * trace + s * s) - r_log(det + T(MIN_FOOTPRINT));
}

template <typename T> R2D_HD void filter_offset_vjp(const T* Tm, T xc, T yc, Lowpass mode, T g, T* g_T, T& g_xc, T& g_yc) {
    if (mode != Lowpass::Coverage) return;
    const T w = Tm[8];
    const T j00 = (Tm[0] - xc * Tm[6]) / w, j01 = (Tm[1] - xc * Tm[7]) / w;
    const T j10 = (Tm[3] - yc * Tm[6]) / w, j11 = (Tm[4] - yc * Tm[7]) / w;
    const T D = j00 * j11 - j01 * j10;
    const T det = D * D, trace = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11, s = T(FILTER_VARIANCE);
    const T a = T(1) / (det + s * trace + s * s);
    const T g_det = g * (a - T(1) / (det + T(MIN_FOOTPRINT))), g_trace = g * s * a;
    const T gD = g_det * T(2) * D;
    const T g00 = gD * j11 + g_trace * T(2) * j00, g01 = -gD * j10 + g_trace * T(2) * j01;
    const T g10 = -gD * j01 + g_trace * T(2) * j10, g11 = gD * j00 + g_trace * T(2) * j11;
    const T inv = T(1) / w;
    // j0c = (T[0][c] - xc T[2][c]) / w, j1c = (T[1][c] - yc T[2][c]) / w
    g_T[0] += g00 * inv;
    g_T[1] += g01 * inv;
    g_T[3] += g10 * inv;
    g_T[4] += g11 * inv;
    g_T[6] -= (g00 * xc + g10 * yc) * inv;
    g_T[7] -= (g01 * xc + g11 * yc) * inv;
    g_xc -= (g00 * Tm[6] + g01 * Tm[7]) * inv;
    g_yc -= (g10 * Tm[6] + g11 * Tm[7]) * inv;
    g_T[8] -= (g00 * j00 + g01 * j01 + g10 * j10 + g11 * j11) * inv;
}

template <typename T> R2D_HD void cross3(const T* a, const T* b, T* out) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

// out += a x b
template <typename T> R2D_HD void cross3_add(const T* a, const T* b, T* out) {
    out[0] += a[1] * b[2] - a[2] * b[1];
    out[1] += a[2] * b[0] - a[0] * b[2];
    out[2] += a[0] * b[1] - a[1] * b[0];
}

// The rows tu' = T_u - xc T_w and tv' = T_v - yc T_w.
template <typename T> R2D_HD void centred_rows(const T* Tm, T xc, T yc, T* tu, T* tv) {
    for (int k = 0; k < 3; ++k) {
        tu[k] = Tm[k] - xc * Tm[6 + k];
        tv[k] = Tm[3 + k] - yc * Tm[6 + k];
    }
}

// surfel_math.intersection_planes: params[0:9] = A, B, C with
// tu' = T_u - xc T_w, tv' = T_v - yc T_w, A = tu' x tv', B = tv' x T_w, C = T_w x tu'.
template <typename T> R2D_HD void intersection_planes(const T* Tm, T xc, T yc, T* params) {
    T tu[3], tv[3];
    const T* tw = Tm + 6;
    centred_rows(Tm, xc, yc, tu, tv);
    cross3(tu, tv, params);
    cross3(tv, tw, params + 3);
    cross3(tw, tu, params + 6);
}

// The cross-product vjp of (A, B, C) = (tu' x tv', tv' x T_w, T_w x tu'): dL/dtu', dL/dtv', dL/dT_w
// (added) of dL/d(A, B, C) = g[0:9].
template <typename T>
R2D_HD void planes_vjp(const T* tu, const T* tv, const T* tw, const T* g, T* g_tu, T* g_tv, T* g_tw) {
    cross3_add(tv, g, g_tu);  // A = tu x tv
    cross3_add(g, tu, g_tv);
    cross3_add(tw, g + 3, g_tv);  // B = tv x tw
    cross3_add(g + 3, tv, g_tw);
    cross3_add(tu, g + 6, g_tw);  // C = tw x tu
    cross3_add(g + 6, tw, g_tu);
}

// dL/dT, dL/dxc, dL/dyc (added) of dL/d(A, B, C) = g_params[0:9].
template <typename T>
R2D_HD void intersection_planes_vjp(const T* Tm, T xc, T yc, const T* g_params, T* g_T, T& g_xc, T& g_yc) {
    T tu[3], tv[3], g_tu[3] = {T(0), T(0), T(0)}, g_tv[3] = {T(0), T(0), T(0)}, g_tw[3] = {T(0), T(0), T(0)};
    const T* tw = Tm + 6;
    centred_rows(Tm, xc, yc, tu, tv);
    planes_vjp(tu, tv, tw, g_params, g_tu, g_tv, g_tw);
    for (int k = 0; k < 3; ++k) {
        g_T[k] += g_tu[k];
        g_T[3 + k] += g_tv[k];
        g_T[6 + k] += g_tw[k] - xc * g_tu[k] - yc * g_tv[k];
    }
    g_xc -= g_tu[0] * tw[0] + g_tu[1] * tw[1] + g_tu[2] * tw[2];
    g_yc -= g_tv[0] * tw[0] + g_tv[1] * tw[1] + g_tv[2] * tw[2];
}

// surfel_math.screen_planes' backward: dL/d(screen offset) (written), 2DGS's densification gradient,
// from the gradient of the zero planes g_planes[0:9]; the offset moves tu'.z and tv'.z by T_w.z each.
template <typename T> R2D_HD void screen_planes_vjp(const T* Tm, T xc, T yc, const T* g_planes, T* g_screen) {
    T tu[3], tv[3], g_tu[3] = {T(0), T(0), T(0)}, g_tv[3] = {T(0), T(0), T(0)}, g_tw[3] = {T(0), T(0), T(0)};
    centred_rows(Tm, xc, yc, tu, tv);
    planes_vjp(tu, tv, Tm + 6, g_planes, g_tu, g_tv, g_tw);
    g_screen[0] = Tm[8] * g_tu[2];
    g_screen[1] = Tm[8] * g_tv[2];
}

// surfel_math.surfel_bounds, in double: the screen box (xmin, xmax, ymin, ymax) of the ellipse
// u²+v² <= c² and the filter disk, c² = 2 ln(255 o), widened by a hair; infinite where the ellipse
// crosses the camera plane. Returns the integer radius.
R2D_HD int64_t surfel_bounds(const double* Tm, double opacity, double offset, int width, int height, double* box) {
    const double cut2 = opacity_cutoff_sq(opacity);
    const double xc = Tm[2] / Tm[8], yc = Tm[5] / Tm[8];
    const double* tw = Tm + 6;
    double tu[3], tv[3];
    for (int k = 0; k < 3; ++k) {
        tu[k] = Tm[k] - xc * tw[k];
        tv[k] = Tm[3 + k] - yc * tw[k];
    }
    const double d = cut2 * (tw[0] * tw[0] + tw[1] * tw[1]) - tw[2] * tw[2];
    const bool bounded = d < 0;
    const double d_safe = bounded ? d : -1.0;
    const double f[3] = {cut2 / d_safe, cut2 / d_safe, -1.0 / d_safe};
    double bx = 0, by = 0, fuu = 0, fvv = 0;
    for (int k = 0; k < 3; ++k) {
        bx += f[k] * tu[k] * tw[k];
        by += f[k] * tv[k] * tw[k];
        fuu += f[k] * tu[k] * tu[k];
        fvv += f[k] * tv[k] * tv[k];
    }
    const double qx = bx * bx - fuu, qy = by * by - fvv;
    const double hx = qx > 0 ? sqrt(qx) : 0.0, hy = qy > 0 ? sqrt(qy) : 0.0;
    const double rq = (cut2 - offset) > 0 ? (cut2 - offset) / 2 : 0.0;
    const double rf = sqrt(rq);
    const double pad = 1e-3 + 1e-6 * (hx + hy);
    if (!bounded) {
        box[0] = box[2] = -INFINITY;
        box[1] = box[3] = INFINITY;
        return width > height ? width : height;
    }
    box[0] = xc + (bx - hx < -rf ? bx - hx : -rf) - pad;
    box[1] = xc + (bx + hx > rf ? bx + hx : rf) + pad;
    box[2] = yc + (by - hy < -rf ? by - hy : -rf) - pad;
    box[3] = yc + (by + hy > rf ? by + hy : rf) + pad;
    const double h = hx > hy ? hx : hy;
    return int64_t(ceil(h > rf ? h : rf));
}

// One surfel's preprocessing outputs (rasterize.render_surfels before the tiles).
template <typename T> struct SurfelOut {
    T center[2];
    T params[SURFEL_PARAMS];
    T normal[3];
    T depth;
    bool visible;
    double box[4];
    int64_t radius;
};

// render_surfels' preprocessing of one surfel: its transform, centre, filter offset, bounds, pair
// parameters, camera-facing normal; the colour (`rgb`, layout `c`) is written by the caller's
// splat_colors. An invisible surfel (centre depth outside (near, far) or opacity <= 1/255) uses
// T = I, as the reference does.
template <typename T>
R2D_HD void surfel_preprocess(const View<T>& v, const T* mean, const T* quat, const T* scale, T opacity, T near, T far,
                              Lowpass mode, int width, int height, SurfelOut<T>& out) {
    T Tm[9], R[9];
    surfel_transform(v, mean, quat, scale, Tm, R);
    out.depth = Tm[8];
    out.visible = Tm[8] > near && Tm[8] < far && opacity > T(ALPHA_THRESHOLD);
    if (!out.visible)
        for (int k = 0; k < 9; ++k) Tm[k] = (k % 4 == 0) ? T(1) : T(0);
    T xc, yc;
    projected_center(Tm, xc, yc);
    const T offset = filter_offset(Tm, xc, yc, mode);
    double T64[9];
    for (int k = 0; k < 9; ++k) T64[k] = double(Tm[k]);
    out.radius = surfel_bounds(T64, double(opacity), double(offset), width, height, out.box);
    intersection_planes(Tm, xc, yc, out.params);
    for (int k = 0; k < 3; ++k) out.params[9 + k] = Tm[6 + k];
    out.params[12] = offset;
    out.center[0] = xc;
    out.center[1] = yc;
    const T n[3] = {R[2], R[5], R[8]};
    const T sign = facing_sign(v, mean, n);
    for (int k = 0; k < 3; ++k) out.normal[k] = n[k] * sign;
}

// The backward of surfel_preprocess: dL/dmean, dL/dquat, dL/dscale (written) from dL/dcenter,
// dL/dparams and dL/dnormal (the colour's is splat_colors_vjp's), and the screen-offset gradient
// from the gradient of the zero screen planes.
template <typename T>
R2D_HD void surfel_preprocess_vjp(const View<T>& v, const T* mean, const T* quat, const T* scale, T opacity, T near,
                                  T far, Lowpass mode, const T* g_center, const T* g_params, const T* g_normal,
                                  const T* g_planes, T* g_mean, T* g_quat, T* g_scale, T* g_screen) {
    T Tm[9], R[9];
    surfel_transform(v, mean, quat, scale, Tm, R);
    const bool visible = Tm[8] > near && Tm[8] < far && opacity > T(ALPHA_THRESHOLD);
    if (!visible)
        for (int k = 0; k < 9; ++k) Tm[k] = (k % 4 == 0) ? T(1) : T(0);
    T xc, yc;
    projected_center(Tm, xc, yc);
    T g_T[9] = {T(0), T(0), T(0), T(0), T(0), T(0), T(0), T(0), T(0)};
    T g_xc = g_center[0], g_yc = g_center[1];
    intersection_planes_vjp(Tm, xc, yc, g_params, g_T, g_xc, g_yc);
    screen_planes_vjp(Tm, xc, yc, g_planes, g_screen);
    for (int k = 0; k < 3; ++k) g_T[6 + k] += g_params[9 + k];
    filter_offset_vjp(Tm, xc, yc, mode, g_params[12], g_T, g_xc, g_yc);
    projected_center_vjp(Tm, g_xc, g_yc, g_T);
    if (!visible)
        for (int k = 0; k < 9; ++k) g_T[k] = T(0);
    T g_R[9] = {T(0), T(0), T(0), T(0), T(0), T(0), T(0), T(0), T(0)};
    const T n[3] = {R[2], R[5], R[8]};
    const T sign = facing_sign(v, mean, n);
    for (int k = 0; k < 3; ++k) g_R[3 * k + 2] = g_normal[k] * sign;
    for (int k = 0; k < 3; ++k) g_mean[k] = T(0);
    for (int k = 0; k < 4; ++k) g_quat[k] = T(0);
    g_scale[0] = g_scale[1] = T(0);
    surfel_transform_vjp(v, quat, scale, R, g_T, g_R, g_mean, g_quat, g_scale);
}

// gaussian_math.project_gaussians and the rest of render_gaussians' preprocessing of one Gaussian
// from quats and scales (gaussian_covariance, antialias_compensation, gaussian_bounds,
// flattest_axis, facing normal): centre, conic + depth (params), dilated covariance, opacity
// (compensated when `antialiased`), visibility, box, radius.
template <typename T> struct GaussianOut {
    T center[2];
    T params[GAUSSIAN_PARAMS];
    T normal[3];
    T opacity;
    T depth;
    bool visible;
    double box[4];
    int64_t radius;
};

// The intermediate values the forward and the backward share.
template <typename T> struct GaussianProj {
    T R[9], M[9], cov_c[9], mc[3], J[6], cov2[3], det;
    T z_safe, tan_x, tan_y, tx, ty;
    bool clamp_x, clamp_y;  // the Jacobian's view direction was clamped (no gradient through it)
    int axis;               // the smallest scale's axis
};

template <typename T>
R2D_HD void gaussian_project(const View<T>& v, const T* mean, const T* quat, const T* scale, int width, int height,
                             T eps2d, GaussianProj<T>& p) {
    quat_to_rotmat(quat, p.R);
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) p.M[3 * r + c] = p.R[3 * r + c] * scale[c];
    T sigma[9], tmp[9];
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) sigma[3 * r + c] = p.M[3 * r] * p.M[3 * c] + p.M[3 * r + 1] * p.M[3 * c + 1] +
                                                       p.M[3 * r + 2] * p.M[3 * c + 2];
    for (int r = 0; r < 3; ++r)  // R_cw Σ
        for (int c = 0; c < 3; ++c)
            tmp[3 * r + c] = v.R[3 * r] * sigma[c] + v.R[3 * r + 1] * sigma[3 + c] + v.R[3 * r + 2] * sigma[6 + c];
    for (int r = 0; r < 3; ++r)  // (R_cw Σ) R_cwᵀ
        for (int c = 0; c < 3; ++c)
            p.cov_c[3 * r + c] = tmp[3 * r] * v.R[3 * c] + tmp[3 * r + 1] * v.R[3 * c + 1] + tmp[3 * r + 2] * v.R[3 * c + 2];
    world_to_camera(v, mean, p.mc);
    const T fx = v.K[0], fy = v.K[4], cx = v.K[2], cy = v.K[5];
    const T z = p.mc[2];
    p.z_safe = z > T(0) ? z : T(1);
    p.tan_x = p.mc[0] / p.z_safe;
    p.tan_y = p.mc[1] / p.z_safe;
    const T lim_x = T(0.3) * T(0.5) * T(width) / fx, lim_y = T(0.3) * T(0.5) * T(height) / fy;
    const T lo_x = -cx / fx - lim_x, hi_x = (T(width) - cx) / fx + lim_x;
    const T lo_y = -cy / fy - lim_y, hi_y = (T(height) - cy) / fy + lim_y;
    p.tx = p.tan_x < lo_x ? lo_x : (p.tan_x > hi_x ? hi_x : p.tan_x);
    p.ty = p.tan_y < lo_y ? lo_y : (p.tan_y > hi_y ? hi_y : p.tan_y);
    p.clamp_x = !(p.tan_x > lo_x && p.tan_x < hi_x);
    p.clamp_y = !(p.tan_y > lo_y && p.tan_y < hi_y);
    p.J[0] = fx / p.z_safe;
    p.J[1] = T(0);
    p.J[2] = -fx * p.tx / p.z_safe;
    p.J[3] = T(0);
    p.J[4] = fy / p.z_safe;
    p.J[5] = -fy * p.ty / p.z_safe;
    T JC[6];  // J cov_c
    for (int r = 0; r < 2; ++r)
        for (int c = 0; c < 3; ++c)
            JC[3 * r + c] = p.J[3 * r] * p.cov_c[c] + p.J[3 * r + 1] * p.cov_c[3 + c] + p.J[3 * r + 2] * p.cov_c[6 + c];
    p.cov2[0] = JC[0] * p.J[0] + JC[1] * p.J[1] + JC[2] * p.J[2] + eps2d;
    p.cov2[1] = JC[0] * p.J[3] + JC[1] * p.J[4] + JC[2] * p.J[5];
    p.cov2[2] = JC[3] * p.J[3] + JC[4] * p.J[4] + JC[5] * p.J[5] + eps2d;
    const T det = p.cov2[0] * p.cov2[2] - p.cov2[1] * p.cov2[1];
    p.det = det > T(1e-30) ? det : T(1e-30);
    p.axis = (scale[1] < scale[0]) ? 1 : 0;
    if (scale[2] < scale[p.axis]) p.axis = 2;
}

// gaussian_math.flattest_axis: the rotation column of the smallest scale (selected without a
// runtime index, so R stays in registers).
template <typename T> R2D_HD void flattest_axis(const GaussianProj<T>& p, T* n) {
    for (int k = 0; k < 3; ++k)
        n[k] = p.axis == 0 ? p.R[3 * k] : (p.axis == 1 ? p.R[3 * k + 1] : p.R[3 * k + 2]);
}

// gaussian_math.antialias_compensation: sqrt(max(det Σ, 0) / det(Σ + eps2d I)).
template <typename T> R2D_HD T antialias_compensation(const T* cov2, T det_blur, T eps2d) {
    const T det_orig = (cov2[0] - eps2d) * (cov2[2] - eps2d) - cov2[1] * cov2[1];
    const T r = det_orig / det_blur;
    return r > T(0) ? r_sqrt(r) : T(0);
}

// gaussian_math.gaussian_bounds, in double: box and radius of the ellipse rho <= 2 ln(255 o).
R2D_HD int64_t gaussian_bounds(const double* cov2, const double* center, double opacity, double* box) {
    double cut2 = opacity_cutoff_sq(opacity);
    cut2 = cut2 > 0 ? cut2 : 0.0;
    const double qx = cut2 * cov2[0], qy = cut2 * cov2[2];
    const double hx = qx > 0 ? sqrt(qx) : 0.0, hy = qy > 0 ? sqrt(qy) : 0.0;
    const double pad = 1e-3 + 1e-6 * (hx + hy);
    box[0] = center[0] - hx - pad;
    box[1] = center[0] + hx + pad;
    box[2] = center[1] - hy - pad;
    box[3] = center[1] + hy + pad;
    return int64_t(ceil(hx > hy ? hx : hy));
}

template <typename T>
R2D_HD void gaussian_preprocess(const View<T>& v, const T* mean, const T* quat, const T* scale, T opacity, T near,
                                T far, T eps2d, bool antialiased, int width, int height, GaussianOut<T>& out) {
    GaussianProj<T> p;
    gaussian_project(v, mean, quat, scale, width, height, eps2d, p);
    out.params[0] = p.cov2[2] / p.det;
    out.params[1] = -p.cov2[1] / p.det;
    out.params[2] = p.cov2[0] / p.det;
    out.params[3] = p.mc[2];
    out.depth = p.mc[2];
    out.center[0] = v.K[0] * p.tan_x + v.K[2];
    out.center[1] = v.K[4] * p.tan_y + v.K[5];
    out.opacity = antialiased ? opacity * antialias_compensation(p.cov2, p.det, eps2d) : opacity;
    out.visible = p.mc[2] > near && p.mc[2] < far && out.opacity > T(ALPHA_THRESHOLD);
    const double cov64[3] = {double(p.cov2[0]), double(p.cov2[1]), double(p.cov2[2])};
    const double c64[2] = {double(out.center[0]), double(out.center[1])};
    out.radius = gaussian_bounds(cov64, c64, double(out.opacity), out.box);
    T n[3];
    flattest_axis(p, n);
    const T sign = facing_sign(v, mean, n);
    for (int k = 0; k < 3; ++k) out.normal[k] = n[k] * sign;
}

// The backward of gaussian_preprocess: dL/dmean, dL/dquat, dL/dscale (written) and dL/dopacity
// (written) from dL/dcenter, dL/dparams, dL/dnormal and dL/d(output opacity).
template <typename T>
R2D_HD void gaussian_preprocess_vjp(const View<T>& v, const T* mean, const T* quat, const T* scale, T opacity,
                                    T eps2d, bool antialiased, int width, int height, const T* g_center,
                                    const T* g_params, const T* g_normal, T g_opacity_out, T* g_mean, T* g_quat,
                                    T* g_scale, T& g_opacity) {
    GaussianProj<T> p;
    gaussian_project(v, mean, quat, scale, width, height, eps2d, p);
    const T fx = v.K[0], fy = v.K[4];
    T g_cov2[3] = {T(0), T(0), T(0)};  // d/d(sxx, sxy, syy)
    T g_mc[3] = {T(0), T(0), g_params[3]};
    T g_tan_x = fx * g_center[0], g_tan_y = fy * g_center[1];
    const T det_raw = p.cov2[0] * p.cov2[2] - p.cov2[1] * p.cov2[1];
    const bool det_free = det_raw > T(1e-30);  // clamp_min: no gradient through a clamped det
    {  // conic = (syy, -sxy, sxx) / det
        const T inv = T(1) / p.det;
        const T a = p.cov2[2] * inv, b = -p.cov2[1] * inv, c = p.cov2[0] * inv;
        g_cov2[2] += g_params[0] * inv;
        g_cov2[1] -= g_params[1] * inv;
        g_cov2[0] += g_params[2] * inv;
        if (det_free) {
            const T g_det = -(g_params[0] * a + g_params[1] * b + g_params[2] * c) * inv;
            g_cov2[0] += g_det * p.cov2[2];
            g_cov2[2] += g_det * p.cov2[0];
            g_cov2[1] -= T(2) * g_det * p.cov2[1];
        }
    }
    g_opacity = g_opacity_out;
    if (antialiased) {
        const T comp = antialias_compensation(p.cov2, p.det, eps2d);
        g_opacity = g_opacity_out * comp;
        if (comp > T(0)) {
            const T g_r = g_opacity_out * opacity / (T(2) * comp);
            const T r = comp * comp;
            const T g_num = g_r / p.det;
            g_cov2[0] += g_num * (p.cov2[2] - eps2d);
            g_cov2[2] += g_num * (p.cov2[0] - eps2d);
            g_cov2[1] -= T(2) * g_num * p.cov2[1];
            if (det_free) {
                const T g_det = -g_r * r / p.det;
                g_cov2[0] += g_det * p.cov2[2];
                g_cov2[2] += g_det * p.cov2[0];
                g_cov2[1] -= T(2) * g_det * p.cov2[1];
            }
        }
    }
    // cov2 = J cov_c Jᵀ (entries [0,0], [0,1], [1,1]): G = the 2x2 gradient, dJ = (G + Gᵀ) J cov_c,
    // dcov_c = Jᵀ G J
    const T G[4] = {g_cov2[0], g_cov2[1], T(0), g_cov2[2]};
    const T S[4] = {T(2) * G[0], G[1] + G[2], G[1] + G[2], T(2) * G[3]};
    T JC[6];
    for (int r = 0; r < 2; ++r)
        for (int c = 0; c < 3; ++c)
            JC[3 * r + c] = p.J[3 * r] * p.cov_c[c] + p.J[3 * r + 1] * p.cov_c[3 + c] + p.J[3 * r + 2] * p.cov_c[6 + c];
    T g_J[6];
    for (int r = 0; r < 2; ++r)
        for (int c = 0; c < 3; ++c) g_J[3 * r + c] = S[2 * r] * JC[c] + S[2 * r + 1] * JC[3 + c];
    T g_cov_c[9];
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
            T sum = T(0);
            for (int r = 0; r < 2; ++r)
                for (int c = 0; c < 2; ++c) sum += p.J[3 * r + a] * G[2 * r + c] * p.J[3 * c + b];
            g_cov_c[3 * a + b] = sum;
        }
    // J = [fx/z, 0, -fx tx/z; 0, fy/z, -fy ty/z]
    const T iz = T(1) / p.z_safe;
    T g_z = -(g_J[0] * fx + g_J[4] * fy) * iz * iz + (g_J[2] * fx * p.tx + g_J[5] * fy * p.ty) * iz * iz;
    if (!p.clamp_x) g_tan_x += -g_J[2] * fx * iz;
    if (!p.clamp_y) g_tan_y += -g_J[5] * fy * iz;
    g_mc[0] += g_tan_x * iz;
    g_mc[1] += g_tan_y * iz;
    g_z -= (g_tan_x * p.tan_x + g_tan_y * p.tan_y) * iz;
    if (p.mc[2] > T(0)) g_mc[2] += g_z;
    // cov_c = R_cw Σ R_cwᵀ: dΣ = R_cwᵀ dcov_c R_cw
    T tmp[9], g_sigma[9];
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b)
            tmp[3 * a + b] = v.R[a] * g_cov_c[b] + v.R[3 + a] * g_cov_c[3 + b] + v.R[6 + a] * g_cov_c[6 + b];
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b)
            g_sigma[3 * a + b] = tmp[3 * a] * v.R[b] + tmp[3 * a + 1] * v.R[3 + b] + tmp[3 * a + 2] * v.R[6 + b];
    // Σ = M Mᵀ: dM = (dΣ + dΣᵀ) M; M = R diag(s)
    T g_R[9];
    for (int k = 0; k < 3; ++k) g_scale[k] = T(0);
    for (int a = 0; a < 3; ++a)
        for (int j = 0; j < 3; ++j) {
            T gm = T(0);
            for (int b = 0; b < 3; ++b) gm += (g_sigma[3 * a + b] + g_sigma[3 * b + a]) * p.M[3 * b + j];
            g_R[3 * a + j] = gm * scale[j];
            g_scale[j] += gm * p.R[3 * a + j];
        }
    T n[3];
    flattest_axis(p, n);
    const T sign = facing_sign(v, mean, n);
    for (int k = 0; k < 3; ++k) {  // column `axis` of g_R, selected without a runtime index
        const T g = g_normal[k] * sign;
        g_R[3 * k] += p.axis == 0 ? g : T(0);
        g_R[3 * k + 1] += p.axis == 1 ? g : T(0);
        g_R[3 * k + 2] += p.axis == 2 ? g : T(0);
    }
    for (int k = 0; k < 4; ++k) g_quat[k] = T(0);
    quat_to_rotmat_vjp(quat, g_R, g_quat);
    for (int j = 0; j < 3; ++j) g_mean[j] = v.R[j] * g_mc[0] + v.R[3 + j] * g_mc[1] + v.R[6 + j] * g_mc[2];
}

// Every array of one preprocessing call (forward outputs, backward inputs and outputs; unused ones
// null). Colours: `color_stride` values per splat (SH [n_coeffs, 3] or `channels`); features
// [colour channels + 3 normal] per splat.
template <typename T> struct PreprocessArgs {
    Kind kind;
    const T *means, *quats, *scales, *opacities, *colors, *viewmat, *K;
    ColorLayout color;
    int color_stride, nf;
    int width, height;
    T near, far, eps2d;
    Lowpass lowpass;
    bool antialiased;
    T *center, *params, *feats, *opacity_out, *depth;  // forward
    double* box;
    bool* visible;
    int64_t* radius;
    const T *g_center, *g_params, *g_feats, *g_opacity_out, *g_planes;  // backward
    T *g_means, *g_quats, *g_scales, *g_opacities, *g_colors, *g_screen;
};

// The forward of splat i: what render_surfels / render_gaussians compute before the tiles.
template <typename T> R2D_HD void preprocess_splat(const PreprocessArgs<T>& a, int64_t i) {
    const View<T> v = load_view(a.viewmat, a.K);
    const T* mean = a.means + 3 * i;
    T* f = a.feats + int64_t(a.nf) * i;
    splat_colors(v, mean, a.colors + int64_t(a.color_stride) * i, a.color, f);
    T* normal = f + a.nf - 3;
    if (a.kind == Kind::Surfel) {
        SurfelOut<T> o;
        surfel_preprocess(v, mean, a.quats + 4 * i, a.scales + 2 * i, a.opacities[i], a.near, a.far, a.lowpass,
                          a.width, a.height, o);
        for (int k = 0; k < SURFEL_PARAMS; ++k) a.params[SURFEL_PARAMS * i + k] = o.params[k];
        for (int k = 0; k < 2; ++k) a.center[2 * i + k] = o.center[k];
        for (int k = 0; k < 3; ++k) normal[k] = o.normal[k];
        for (int k = 0; k < 4; ++k) a.box[4 * i + k] = o.box[k];
        a.opacity_out[i] = a.opacities[i];
        a.depth[i] = o.depth;
        a.visible[i] = o.visible;
        a.radius[i] = o.radius;
        return;
    }
    GaussianOut<T> o;
    gaussian_preprocess(v, mean, a.quats + 4 * i, a.scales + 3 * i, a.opacities[i], a.near, a.far, a.eps2d,
                        a.antialiased, a.width, a.height, o);
    for (int k = 0; k < GAUSSIAN_PARAMS; ++k) a.params[GAUSSIAN_PARAMS * i + k] = o.params[k];
    for (int k = 0; k < 2; ++k) a.center[2 * i + k] = o.center[k];
    for (int k = 0; k < 3; ++k) normal[k] = o.normal[k];
    for (int k = 0; k < 4; ++k) a.box[4 * i + k] = o.box[k];
    a.opacity_out[i] = o.opacity;
    a.depth[i] = o.depth;
    a.visible[i] = o.visible;
    a.radius[i] = o.radius;
}

// The backward of splat i (the camera gets no gradient).
template <typename T> R2D_HD void preprocess_splat_vjp(const PreprocessArgs<T>& a, int64_t i) {
    const View<T> v = load_view(a.viewmat, a.K);
    const T* mean = a.means + 3 * i;
    const T* g_f = a.g_feats + int64_t(a.nf) * i;
    const T* g_normal = g_f + a.nf - 3;
    T* g_mean = a.g_means + 3 * i;
    if (a.kind == Kind::Surfel) {
        surfel_preprocess_vjp(v, mean, a.quats + 4 * i, a.scales + 2 * i, a.opacities[i], a.near, a.far, a.lowpass,
                              a.g_center + 2 * i, a.g_params + SURFEL_PARAMS * i, g_normal,
                              a.g_planes + PLANE_PARAMS * i, g_mean, a.g_quats + 4 * i, a.g_scales + 2 * i,
                              a.g_screen + 2 * i);
        a.g_opacities[i] = a.g_opacity_out[i];
    } else {
        gaussian_preprocess_vjp(v, mean, a.quats + 4 * i, a.scales + 3 * i, a.opacities[i], a.eps2d, a.antialiased,
                                a.width, a.height, a.g_center + 2 * i, a.g_params + GAUSSIAN_PARAMS * i, g_normal,
                                a.g_opacity_out[i], g_mean, a.g_quats + 4 * i, a.g_scales + 3 * i, a.g_opacities[i]);
    }
    splat_colors_vjp(v, mean, a.colors + int64_t(a.color_stride) * i, a.color, g_f,
                     a.g_colors + int64_t(a.color_stride) * i, g_mean);
}

}  // namespace r2d

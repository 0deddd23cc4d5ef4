// The torch operators of the fused preprocessing (preprocess_math.h), shared by the host build and
// the CUDA build: argument checks, output allocation and the PreprocessArgs of one call; the backend
// supplies the loop over splats (a CPU parallel loop, or a kernel with one thread per splat).
#pragma once

#include <torch/extension.h>

#include <vector>

#include "preprocess_math.h"

namespace r2d {

struct PreprocessConfig {
    int64_t kind, sh_degree, width, height, lowpass;
    double near, far, eps2d;
    bool antialiased;
};

inline void check_same(const torch::Tensor& t, const torch::Tensor& ref, const char* name) {
    TORCH_CHECK(t.device() == ref.device(), "rasterizer_cuda: ", name, " is on ", t.device(), ", means on ",
                ref.device());
    TORCH_CHECK(t.scalar_type() == ref.scalar_type(), "rasterizer_cuda: ", name, " must have the dtype of means");
}

inline void check_shape(const torch::Tensor& t, std::vector<int64_t> shape, const char* name) {
    TORCH_CHECK(t.sizes() == c10::IntArrayRef(shape), "rasterizer_cuda: ", name, " has shape ", t.sizes(),
                ", expected ", c10::IntArrayRef(shape));
}

// The colour layout of `colors` ([N, C] precomputed, or [N, K, 3] SH with sh_degree >= 0).
inline ColorLayout color_layout(const torch::Tensor& colors, int64_t sh_degree) {
    if (sh_degree < 0) {
        TORCH_CHECK(colors.dim() == 2 && colors.size(1) + 3 <= MAX_FEATURES,
                    "rasterizer_cuda: colors must be [N, C] with C <= ", MAX_FEATURES - 3);
        return {-1, 0, int(colors.size(1))};
    }
    TORCH_CHECK(sh_degree <= 3 && colors.dim() == 3 && colors.size(2) == 3 &&
                    colors.size(1) >= (sh_degree + 1) * (sh_degree + 1) && colors.size(1) <= MAX_SH_COEFFS,
                "rasterizer_cuda: colors must be [N, K, 3] SH coefficients with (sh_degree + 1)^2 <= K <= 16");
    return {int(sh_degree), int(colors.size(1)), 3};
}

inline void check_preprocess(const torch::Tensor& means, const torch::Tensor& quats, const torch::Tensor& scales,
                             const torch::Tensor& opacities, const torch::Tensor& colors, const torch::Tensor& viewmat,
                             const torch::Tensor& K, const PreprocessConfig& c) {
    TORCH_CHECK(c.kind == 0 || c.kind == 1, "rasterizer_cuda: kind must be 0 (surfel) or 1 (gaussian)");
    TORCH_CHECK(c.lowpass >= 0 && c.lowpass <= 2, "rasterizer_cuda: lowpass must be 0, 1 or 2");
    TORCH_CHECK(means.dim() == 2 && means.size(1) == 3, "rasterizer_cuda: means must be [N, 3]");
    const int64_t n = means.size(0);
    TORCH_CHECK(n < (int64_t(1) << 31), "rasterizer_cuda: too many splats");
    check_shape(quats, {n, 4}, "quats");
    check_shape(scales, {n, c.kind == 0 ? 2 : 3}, "scales");
    check_shape(opacities, {n}, "opacities");
    TORCH_CHECK(colors.dim() >= 2 && colors.size(0) == n, "rasterizer_cuda: colors must have N rows");
    check_shape(viewmat, {4, 4}, "viewmat");
    check_shape(K, {3, 3}, "K");
    const torch::Tensor* all[] = {&quats, &scales, &opacities, &colors, &viewmat, &K};
    const char* names[] = {"quats", "scales", "opacities", "colors", "viewmat", "K"};
    for (int k = 0; k < 6; ++k) check_same(*all[k], means, names[k]);
    color_layout(colors, c.sh_degree);
}

// The checked, contiguous inputs of one call.
struct PreprocessInputs {
    torch::Tensor means, quats, scales, opacities, colors, viewmat, K;
};

inline PreprocessInputs preprocess_inputs(const torch::Tensor& means, const torch::Tensor& quats,
                                          const torch::Tensor& scales, const torch::Tensor& opacities,
                                          const torch::Tensor& colors, const torch::Tensor& viewmat,
                                          const torch::Tensor& K, const PreprocessConfig& c) {
    check_preprocess(means, quats, scales, opacities, colors, viewmat, K, c);
    return {means.contiguous(), quats.contiguous(),   scales.contiguous(), opacities.contiguous(),
            colors.contiguous(), viewmat.contiguous(), K.contiguous()};
}

template <typename T> PreprocessArgs<T> preprocess_args(const PreprocessInputs& in, const PreprocessConfig& c) {
    PreprocessArgs<T> a{};
    a.kind = c.kind == 0 ? Kind::Surfel : Kind::Gaussian;
    a.means = in.means.data_ptr<T>();
    a.quats = in.quats.data_ptr<T>();
    a.scales = in.scales.data_ptr<T>();
    a.opacities = in.opacities.data_ptr<T>();
    a.colors = in.colors.data_ptr<T>();
    a.viewmat = in.viewmat.data_ptr<T>();
    a.K = in.K.data_ptr<T>();
    a.color = color_layout(in.colors, c.sh_degree);
    a.color_stride = int(in.colors.numel() / std::max<int64_t>(in.colors.size(0), 1));
    a.nf = a.color.channels + 3;
    a.width = int(c.width);
    a.height = int(c.height);
    a.near = T(c.near);
    a.far = T(c.far);
    a.eps2d = T(c.eps2d);
    a.lowpass = Lowpass(c.lowpass);
    a.antialiased = c.antialiased;
    return a;
}

// Forward: [center [N,2], params [N,Q], feats [N,C+3], opacity [N] (compensated for antialiased
// Gaussians), box [N,4] float64, visible [N] bool, depth [N], radius [N] int64].
// `loop(args, n, backward)` runs preprocess_splat (backward: preprocess_splat_vjp) for splats 0..n-1.
template <typename T, typename Loop>
std::vector<torch::Tensor> preprocess_forward_op(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                                 torch::Tensor opacities, torch::Tensor colors, torch::Tensor viewmat,
                                                 torch::Tensor K, const PreprocessConfig& c, const Loop& loop) {
    const PreprocessInputs in = preprocess_inputs(means, quats, scales, opacities, colors, viewmat, K, c);
    const int64_t n = means.size(0);
    PreprocessArgs<T> a = preprocess_args<T>(in, c);
    auto opt = means.options();
    auto center = torch::empty({n, 2}, opt);
    auto params = torch::empty({n, c.kind == 0 ? SURFEL_PARAMS : GAUSSIAN_PARAMS}, opt);
    auto feats = torch::empty({n, int64_t(a.nf)}, opt);
    auto opacity = torch::empty({n}, opt);
    auto depth = torch::empty({n}, opt);
    auto box = torch::empty({n, 4}, opt.dtype(torch::kFloat64));
    auto visible = torch::empty({n}, opt.dtype(torch::kBool));
    auto radius = torch::empty({n}, opt.dtype(torch::kInt64));
    a.center = center.data_ptr<T>();
    a.params = params.data_ptr<T>();
    a.feats = feats.data_ptr<T>();
    a.opacity_out = opacity.data_ptr<T>();
    a.depth = depth.data_ptr<T>();
    a.box = box.data_ptr<double>();
    a.visible = visible.data_ptr<bool>();
    a.radius = radius.data_ptr<int64_t>();
    if (n > 0) loop(a, n, false);
    return {center, params, feats, opacity, box, visible, depth, radius};
}

// Backward: [g_means, g_quats, g_scales, g_opacities, g_colors, g_screen [N,2] (surfels: 2DGS's
// densification gradient; zeros for Gaussians)] from the gradients of the forward's first four outputs
// and of the zero screen planes [N,9] (surfel_math.screen_planes; unused for Gaussians).
template <typename T, typename Loop>
std::vector<torch::Tensor> preprocess_backward_op(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                                  torch::Tensor opacities, torch::Tensor colors, torch::Tensor viewmat,
                                                  torch::Tensor K, const PreprocessConfig& c, torch::Tensor g_center,
                                                  torch::Tensor g_params, torch::Tensor g_feats,
                                                  torch::Tensor g_opacity, torch::Tensor g_planes, const Loop& loop) {
    const PreprocessInputs in = preprocess_inputs(means, quats, scales, opacities, colors, viewmat, K, c);
    const int64_t n = means.size(0);
    PreprocessArgs<T> a = preprocess_args<T>(in, c);
    check_shape(g_center, {n, 2}, "grad of center");
    check_shape(g_params, {n, c.kind == 0 ? SURFEL_PARAMS : GAUSSIAN_PARAMS}, "grad of pair params");
    check_shape(g_feats, {n, a.nf}, "grad of feats");
    check_shape(g_opacity, {n}, "grad of opacities");
    check_shape(g_planes, {n, PLANE_PARAMS}, "grad of screen planes");
    const torch::Tensor* grads[] = {&g_center, &g_params, &g_feats, &g_opacity, &g_planes};
    for (const torch::Tensor* g : grads) check_same(*g, means, "a gradient");
    g_center = g_center.contiguous();
    g_params = g_params.contiguous();
    g_feats = g_feats.contiguous();
    g_opacity = g_opacity.contiguous();
    g_planes = g_planes.contiguous();
    auto g_means = torch::zeros_like(in.means), g_quats = torch::zeros_like(in.quats);
    auto g_scales = torch::zeros_like(in.scales), g_opacities = torch::zeros_like(in.opacities);
    auto g_colors = torch::zeros_like(in.colors);
    auto g_screen = torch::zeros({n, 2}, means.options());
    a.g_center = g_center.data_ptr<T>();
    a.g_params = g_params.data_ptr<T>();
    a.g_feats = g_feats.data_ptr<T>();
    a.g_opacity_out = g_opacity.data_ptr<T>();
    a.g_planes = g_planes.data_ptr<T>();
    a.g_means = g_means.data_ptr<T>();
    a.g_quats = g_quats.data_ptr<T>();
    a.g_scales = g_scales.data_ptr<T>();
    a.g_opacities = g_opacities.data_ptr<T>();
    a.g_colors = g_colors.data_ptr<T>();
    a.g_screen = g_screen.data_ptr<T>();
    if (n > 0) loop(a, n, true);
    return {g_means, g_quats, g_scales, g_opacities, g_colors, g_screen};
}

}  // namespace r2d

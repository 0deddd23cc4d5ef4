"""PyTorch reference backend of rasterizer_cuda (the oracle the CUDA kernels are tested against)."""

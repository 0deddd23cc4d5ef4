"""pytest set-up: `gpu` tests are skipped without CUDA; no test reaches the network."""

from __future__ import annotations

import pytest
import torch


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA GPU")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _no_network_and_a_private_cache(tmp_path_factory, monkeypatch):
    """Tests never download: models by name resolve offline, into a cache of their own."""
    monkeypatch.setenv("SUGAR2D_OFFLINE", "1")
    monkeypatch.setenv("SUGAR2D_CACHE", str(tmp_path_factory.mktemp("sugar2d-cache")))
    monkeypatch.delenv("SUGAR2D_METRIC3D_ONNX", raising=False)
    monkeypatch.delenv("HF_ENDPOINT", raising=False)

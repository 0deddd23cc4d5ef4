"""Models by name: cache, pinned download, size/hash checks and the offline message, against a loopback server."""

from __future__ import annotations

import hashlib
import http.server
import json
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from sugar2d_method.priors import model_hub
from sugar2d_method.priors.model_hub import HubFile, cached_path, resolve_model
from tests import onnx_fixtures as fx

NAME = "tiny-metric3d"


class Server:
    """A loopback HTTP server of {url path: bytes}; `truncate` sends only half of each file."""

    def __init__(self, files: dict, truncate: bool = False) -> None:
        self.files, self.truncate, self.requests = files, truncate, []
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 (http.server's name)
                outer.requests.append(self.path)
                body = outer.files.get(self.path)
                if body is None:
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body[: len(body) // 2] if outer.truncate else body)
                if outer.truncate:
                    self.close_connection = True

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_port}"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def hub(tmp_path, monkeypatch):
    """A known model served from 127.0.0.1, downloads switched on."""
    body = fx.build(tmp_path / "model.onnx").read_bytes()
    entry = HubFile("test/tiny-metric3d", "0123456789abcdef0123456789abcdef01234567", "onnx/model.onnx", len(body),
                    hashlib.sha256(body).hexdigest())
    monkeypatch.setitem(model_hub.KNOWN_MODELS, NAME, entry)
    monkeypatch.delenv("SUGAR2D_OFFLINE", raising=False)
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
    path = f"/{entry.repo}/resolve/{entry.revision}/{entry.filename}"
    servers = []

    def serve(truncate: bool = False, files: dict | None = None) -> Server:
        server = Server(files if files is not None else {path: body}, truncate)
        servers.append(server)
        monkeypatch.setenv("HF_ENDPOINT", server.url)
        return server

    yield serve, body, path
    for s in servers:
        s.close()


def _cache_files() -> list:
    root = model_hub.cache_dir()
    return sorted(p.name for p in root.rglob("*") if p.is_file()) if root.exists() else []


def test_download_once_into_the_cache_from_the_pinned_revision(hub):
    serve, body, path = hub
    server = serve()
    seen = []
    got = resolve_model(NAME, progress=lambda desc, total: (lambda n: seen.append((desc, total, n))))
    assert got == cached_path(NAME) and got.read_bytes() == body
    assert server.requests == [path] and "0123456789abcdef" in path
    assert sum(n for _, _, n in seen) == len(body) and seen[0][1] == len(body)
    assert resolve_model(NAME) == got and server.requests == [path]  # a hit: no second request
    assert _cache_files() == ["model.onnx"]


def test_an_interrupted_download_leaves_nothing_in_the_cache(hub):
    serve, body, _ = hub
    serve(truncate=True)
    with pytest.raises(ValueError, match=rf"model {NAME}: download from .* (ended|failed) after .*nothing was kept"):
        resolve_model(NAME, progress=lambda d, t: (lambda n: None))
    assert _cache_files() == []
    serve()
    assert resolve_model(NAME, progress=lambda d, t: (lambda n: None)).read_bytes() == body


def test_a_file_with_another_hash_is_not_kept(hub, monkeypatch):
    serve, body, _ = hub
    entry = model_hub.KNOWN_MODELS[NAME]
    monkeypatch.setitem(model_hub.KNOWN_MODELS, NAME, HubFile(entry.repo, entry.revision, entry.filename, entry.size, "0" * 64))
    serve()
    with pytest.raises(ValueError, match=rf"has sha256 {hashlib.sha256(body).hexdigest()}, expected 0000"):
        resolve_model(NAME, progress=lambda d, t: (lambda n: None))
    assert _cache_files() == []


def test_a_missing_file_on_the_server_is_reported(hub):
    serve, _, _ = hub
    serve(files={})
    with pytest.raises(ValueError, match=r"failed after 0 bytes \(Not Found\)"):
        resolve_model(NAME, progress=lambda d, t: (lambda n: None))
    assert _cache_files() == []


@pytest.mark.parametrize("variable", ["SUGAR2D_OFFLINE", "HF_HUB_OFFLINE"])
def test_offline_the_message_says_what_where_and_how(hub, monkeypatch, variable):
    serve, _, path = hub
    server = serve()
    monkeypatch.setenv(variable, "1")
    with pytest.raises(ValueError) as err:
        resolve_model(NAME)
    msg = str(err.value)
    assert "\n" not in msg and server.requests == []
    assert f"looked for {cached_path(NAME)}" in msg and "downloads are off" in msg
    assert f"curl -L -o model.onnx {server.url}{path}" in msg and f"copy the file to {cached_path(NAME)}" in msg


def test_no_connection_gives_the_offline_message(hub, monkeypatch):
    serve, _, _ = hub
    server = serve()
    url = server.url
    server.close()
    monkeypatch.setenv("HF_ENDPOINT", url)  # nothing listens there now
    with pytest.raises(ValueError, match=r"not in the cache .* and the download failed .*curl -L -o"):
        resolve_model(NAME)
    assert _cache_files() == []


def test_paths_names_and_the_default(tmp_path, monkeypatch):
    f = tmp_path / "mine.onnx"
    f.write_bytes(b"x")
    assert resolve_model(str(f)) == f
    with pytest.raises(ValueError, match=r"model 'nope.onnx': no such file, and not a known model name \(known: metric3d-vit-small, metric3d-vit-large"):
        resolve_model("nope.onnx")
    assert model_hub.model_spec(None) == "metric3d-vit-small"
    monkeypatch.setenv("SUGAR2D_METRIC3D_ONNX", str(f))
    assert resolve_model(None) == f
    assert model_hub.KNOWN_MODELS["metric3d-vit-small"].size == 75_778_144


def test_a_wrong_sized_cached_file_is_refused(hub):
    target = cached_path(NAME)
    target.parent.mkdir(parents=True)
    target.write_bytes(b"short")
    with pytest.raises(ValueError, match=r"5 bytes, but tiny-metric3d has .*delete it to download again"):
        resolve_model(NAME)


def test_sugar2d_priors_and_ns_train_get_the_default_model_by_name(hub, tmp_path, monkeypatch):
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    from sugar2d_method.cli import priors as priors_cli
    from sugar2d_method.data.datamanager import Sugar2DDataManagerConfig
    from sugar2d_method.synth.scene import SynthConfig, write_scene

    serve, _, _ = hub
    server = serve()
    scene = tmp_path / "scene"
    write_scene(scene, SynthConfig(views=4, width=64, height=48))
    monkeypatch.setattr(sys, "argv", ["sugar2d-priors", "--data", str(scene), "--model", NAME, "--input-size", "56", "84",
                                      "--output", str(tmp_path / "by_name")])
    priors_cli.entrypoint()
    manifest = json.loads((tmp_path / "by_name" / "manifest.json").read_text())
    assert manifest["model"] == str(cached_path(NAME)) and manifest["normals"] == "predicted"
    assert len(server.requests) == 1
    # ns-train sugar2d --data SCENE with no priors and no model named: the default model, fetched once
    monkeypatch.setattr(model_hub, "DEFAULT_MODEL", NAME)
    cached_path(NAME).unlink()
    dm = Sugar2DDataManagerConfig(dataparser=NerfstudioDataParserConfig(data=scene, load_3D_points=True)).setup(device="cpu")
    assert len(server.requests) == 2 and dm.train_dataset.metadata["has_prior_confidence"]
    assert np.isfinite(dm.cached_train[0]["prior_depth"].numpy()).all()

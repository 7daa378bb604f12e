"""``python -m geo_transfer.models.backbones download`` against a fake model hub on 127.0.0.1.

The server speaks the part of the hub protocol that ``huggingface_hub.hf_hub_download`` uses: ``HEAD``
then ``GET`` of ``/{repo}/resolve/main/{file}``, answered with ``X-Repo-Commit``, ``ETag`` and
``Content-Length``, and a 404 with ``X-Error-Code: EntryNotFound`` for a file the repository lacks
(timm then falls back from ``model.safetensors`` to ``pytorch_model.bin``). It serves random-init state
dicts under the exact repository and file names that timm and open_clip request, so the download path
is exercised without the internet; the saved weight files are compared with what was served.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import stat
import subprocess
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save, save_file

from conftest import ROOT

COMMIT = "0123456789abcdef0123456789abcdef01234567"
RESOLVE = re.compile(r"^/(?P<repo>[^/]+/[^/]+)/resolve/(?P<rev>[^/]+)/(?P<file>[^?]+)")


class FakeHub:
    """A minimal model hub on ``127.0.0.1`` (a free port), serving ``files`` ``{(repo, file): bytes}``.

    Attributes:
        fail: ``(status, X-Error-Code or None)`` to answer every request with, e.g. ``(500, None)``.
        requests: ``(method, path)`` of every request, in order.
    """

    def __init__(self, files: dict[tuple[str, str], bytes]) -> None:
        self.files, self.fail, self.requests = files, None, []
        hub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:  # quiet
                pass

            def do_HEAD(self) -> None:
                self._answer(body=False)

            def do_GET(self) -> None:
                self._answer(body=True)

            def _answer(self, body: bool) -> None:
                hub.requests.append((self.command, self.path))
                m = RESOLVE.match(self.path)
                if hub.fail is not None:
                    return self._error(*hub.fail)
                if m is None or not any(repo == m["repo"] for repo, _ in hub.files):
                    return self._error(401, "RepoNotFound")  # what the hub answers for an unknown repo
                data = hub.files.get((m["repo"], m["file"]))
                if data is None:
                    return self._error(404, "EntryNotFound")
                self.send_response(200)
                self.send_header("Content-Type", "application/octet-stream")
                self.send_header("Content-Length", str(len(data)))
                self.send_header("ETag", f'"{hashlib.sha256(data).hexdigest()}"')
                self.send_header("X-Repo-Commit", COMMIT)
                self.end_headers()
                if body:
                    self.wfile.write(data)

            def _error(self, status: int, code: str | None) -> None:
                payload = json.dumps({"error": f"fake hub: {code or status}"}).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                if code:
                    self.send_header("X-Error-Code", code)
                    self.send_header("X-Error-Message", f"fake hub: {code}")
                self.end_headers()
                if self.command != "HEAD":
                    self.wfile.write(payload)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> FakeHub:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()


def _served(names: list[str], safetensors_for: tuple[str, ...] = (), half: bool = False,
            bin_for: tuple[str, ...] = ()):
    """Random-init library state dicts of ``names`` under the repo and file the libraries request.

    timm repos get ``pytorch_model.bin`` only (so timm's ``model.safetensors`` request meets a 404 and falls
    back), except those in ``safetensors_for``; open_clip repos get ``open_clip_model.safetensors``, except
    those in ``bin_for``, which get ``open_clip_pytorch_model.bin`` (open_clip's fallback).
    Returns ``(files, state dicts by name)``.
    """
    from geo_transfer.models.backbones import BACKBONES
    from geo_transfer.models.backbones.libraries import library_model

    files, states = {}, {}
    for name in names:
        spec = BACKBONES[name]
        sd = {k: v.detach().contiguous().clone() for k, v in library_model(spec, None, None).state_dict().items()}
        if half:  # half the bytes to serve; the loaders cast into the float32 parameters
            sd = {k: v.half() if v.is_floating_point() else v for k, v in sd.items()}
        states[name] = sd
        if spec.library == "timm":
            repo = f"timm/{spec.model_id}"
            if name in safetensors_for:
                files[(repo, "model.safetensors")] = save(sd)
            else:
                buf = io.BytesIO()
                torch.save(sd, buf)
                files[(repo, "pytorch_model.bin")] = buf.getvalue()
        else:
            import open_clip

            repo = open_clip.get_pretrained_cfg(spec.model_id, spec.pretrained_tag)["hf_hub"].strip("/")
            if name in bin_for:
                buf = io.BytesIO()
                torch.save(sd, buf)
                files[(repo, "open_clip_pytorch_model.bin")] = buf.getvalue()
            else:
                files[(repo, "open_clip_model.safetensors")] = save(sd)
    return files, states


def _download(hub: FakeHub, weights: Path, names: list[str], tmp_path: Path, umask: int = 0o002,
              small: bool = False):
    env = {**os.environ, "HF_ENDPOINT": hub.url, "HF_HUB_OFFLINE": "0", "HF_HOME": str(tmp_path / "hf"),
           "HF_HUB_DISABLE_TELEMETRY": "1", "HF_HUB_ETAG_TIMEOUT": "5", "HF_HUB_DOWNLOAD_TIMEOUT": "60",
           "NO_PROXY": "127.0.0.1", "no_proxy": "127.0.0.1"}
    for key in ("HTTP_PROXY", "HTTPS_PROXY", "http_proxy", "https_proxy", "ALL_PROXY", "all_proxy", "HF_TOKEN"):
        env.pop(key, None)
    args = ["download", "--dir", str(weights), *names]
    if small:  # the libraries build the architectures small, as in the test process (test_backbones_beyond)
        command = ["-c", "import sys, pytest; sys.path.insert(0, 'tests'); "
                   "from test_backbones_beyond import shrink_libraries; shrink_libraries(pytest.MonkeyPatch()); "
                   f"from geo_transfer.models.backbones.__main__ import main; sys.exit(main({args!r}))"]
    else:
        command = ["-m", "geo_transfer.models.backbones", *args]
    return subprocess.run([sys.executable, *command], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=1800, preexec_fn=lambda: os.umask(umask))


def _check_saved(path: Path, served: dict[str, torch.Tensor]) -> None:
    saved = load_file(path)
    assert set(saved) == set(served)
    for k, v in served.items():
        assert torch.equal(saved[k], v.to(saved[k].dtype)), k


def test_download_through_the_hub_protocol_with_group_permissions(tmp_path):
    files, states = _served(["tiny_resnet", "tiny_vit"], safetensors_for=("tiny_vit",))
    weights = tmp_path / "weights"
    with FakeHub(files) as hub:
        r = _download(hub, weights, ["tiny_resnet", "tiny_vit"], tmp_path, umask=0o002)
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("tiny_resnet", "tiny_vit"):
        path = weights / f"{name}.safetensors"
        _check_saved(path, states[name])
        assert stat.S_IMODE(path.stat().st_mode) == 0o664  # as any other output under umask 002, not 0600
    asked = [(m, p.split("?")[0]) for m, p in hub.requests]
    # timm asks for model.safetensors first and falls back to pytorch_model.bin on the 404
    assert ("HEAD", "/timm/test_resnet.r160_in1k/resolve/main/model.safetensors") in asked
    assert ("GET", "/timm/test_resnet.r160_in1k/resolve/main/pytorch_model.bin") in asked
    assert ("GET", "/timm/test_vit.r160_in1k/resolve/main/model.safetensors") in asked


@pytest.mark.parametrize("fail, fix", [
    ((401, "RepoNotFound"), r"the repository or file is not on the hub"),
    ((403, "GatedRepo"), r"log in with `huggingface-cli login` or set HF_TOKEN"),
    # the hub client retries server errors with a back-off (about a minute)
    pytest.param((500, None), r"server error: run the download again later", marks=pytest.mark.slow),
])
def test_hub_error_is_one_line_and_a_rerun_continues(tmp_path, fail, fix):
    files, states = _served(["tiny_resnet", "tiny_vit"])
    weights = tmp_path / "weights"
    weights.mkdir()
    save_file(states["tiny_vit"], weights / "tiny_vit.safetensors")  # fetched by an earlier run
    kept = (weights / "tiny_vit.safetensors").stat().st_mtime_ns
    with FakeHub(files) as hub:
        hub.fail = fail
        r = _download(hub, weights, ["tiny_vit", "tiny_resnet"], tmp_path)
        lines = [line for line in r.stderr.splitlines() if line.startswith("error:")]
        assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-3000:]
        assert "backbone 'tiny_resnet'" in lines[0] and "timm/test_resnet.r160_in1k" in lines[0]
        assert re.search(fix, lines[0]), lines[0]
        assert (weights / "tiny_vit.safetensors").stat().st_mtime_ns == kept  # saved files stay
        assert not (weights / "tiny_resnet.safetensors").exists() and not list(weights.glob(".*.tmp"))
        if fail[0] != 401:
            return
        hub.fail = None  # the re-run fetches only what is missing
        r = _download(hub, weights, ["tiny_vit", "tiny_resnet"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (weights / "tiny_vit.safetensors").stat().st_mtime_ns == kept
    _check_saved(weights / "tiny_resnet.safetensors", states["tiny_resnet"])


@pytest.mark.slow
def test_all_seven_paper_backbones_download_from_the_hub(tmp_path):
    from geo_transfer.models.backbones import PAPER_BACKBONES, create_backbone

    names = list(PAPER_BACKBONES)
    files, states = _served(names, safetensors_for=("dino_vitb16",), half=True)
    weights = tmp_path / "weights"
    with FakeHub(files) as hub:
        r = _download(hub, weights, names, tmp_path)
        assert r.returncode == 0, r.stderr[-3000:]
    del files
    for name in names:
        _check_saved(weights / f"{name}.safetensors", states[name])
        create_backbone(name, weights_dir=weights)  # and the library loader reads it back


def test_the_six_beyond_the_paper_download_under_their_hub_names(tmp_path, monkeypatch):
    """The real repositories and files (timm's and open_clip's pretrained configs), small state dicts in them:
    each saved file is what was served, carries its provenance record, and is read back by the library loader."""
    from test_backbones_beyond import shrink_libraries

    from geo_transfer.models.backbones import (
        BEYOND_PAPER_BACKBONES,
        create_backbone,
        sha256_of,
    )
    from geo_transfer.models.backbones.weight_files import read_provenance

    shrink_libraries(monkeypatch)
    names = list(BEYOND_PAPER_BACKBONES)
    files, states = _served(names, safetensors_for=("dinov3_convnext_b", "dinov3_vitb16"),
                            bin_for=("laion_convnext_b",))
    assert {repo for repo, _ in files} == {
        "timm/convnext_base.dinov3_lvd1689m", "timm/vit_base_patch16_dinov3.lvd1689m",
        "timm/vit_base_patch14_reg4_dinov2.lvd142m", "laion/CLIP-convnext_base-laion400M-s13B-b51K",
        "timm/vit_base_patch16_clip_224.laion400m_e32", "timm/ViT-B-16-SigLIP2"}
    weights = tmp_path / "weights"
    with FakeHub(files) as hub:
        r = _download(hub, weights, names, tmp_path, small=True)
    assert r.returncode == 0, r.stderr[-3000:]
    asked = {(m, p.split("?")[0]) for m, p in hub.requests}
    assert ("GET", "/timm/convnext_base.dinov3_lvd1689m/resolve/main/model.safetensors") in asked
    assert ("GET", "/timm/vit_base_patch14_reg4_dinov2.lvd142m/resolve/main/pytorch_model.bin") in asked
    assert ("GET", "/laion/CLIP-convnext_base-laion400M-s13B-b51K/resolve/main/open_clip_pytorch_model.bin") in asked
    assert ("GET", "/timm/ViT-B-16-SigLIP2/resolve/main/open_clip_model.safetensors") in asked
    for name in names:
        path = weights / f"{name}.safetensors"
        _check_saved(path, states[name])
        record = read_provenance(path)
        assert record["backbone"] == name and record["sha256"] == sha256_of(path)
        b = create_backbone(name, weights_dir=weights)  # the provenance check, then the library loader
        assert b.weights_file == path and b.weights_sha256 == record["sha256"]

"""``python -m geo_transfer.data fetch`` against a local HTTP server on 127.0.0.1 that serves small archives made
here: downloads, a transfer that breaks off and resumes (HTTP Range), corrupted archives refused with one error
line, the licence gate, ``--from-archives`` and the atomic extraction (a root that exists is complete)."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import tarfile
import threading
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from geo_transfer.data.commands import main as commands
from geo_transfer.data.commands.fetch import BASE_URL_ENV, MARKER
from geo_transfer.data.flyingthings import flyingthings_official
from geo_transfer.data.imagenette import imagenette_official
from geo_transfer.data.kitti import kitti_official


def _corrupted(data: bytes, i: int) -> bytes:
    return data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:]


# --- a local server ---------------------------------------------------------------------------------------------

class Server:
    """Serves ``files`` (name -> bytes) on 127.0.0.1 with Range support. ``cut[name] = n``: the next full transfer
    of ``name`` sends its whole Content-Length header but only ``n`` bytes; ``corrupt[name] = i``: ``name`` is served with
    byte ``i`` changed. ``requests`` logs ``(name, Range header)``."""

    def __init__(self) -> None:
        self.files: dict[str, bytes] = {}
        self.cut: dict[str, int] = {}
        self.corrupt: dict[str, int] = {}
        self.requests: list[tuple[str, str | None]] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                name = self.path.lstrip("/")
                rng = self.headers.get("Range")
                server.requests.append((name, rng))
                data = server.files.get(name)
                if data is None:
                    self.send_error(404)
                    return
                if name in server.corrupt:
                    data = _corrupted(data, server.corrupt[name])
                if rng:
                    start = int(rng.removeprefix("bytes=").split("-")[0])
                    if start >= len(data):
                        self.send_response(416)
                        self.send_header("Content-Range", f"bytes */{len(data)}")
                        self.end_headers()
                        return
                    self.send_response(206)
                    self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
                    self.send_header("Content-Length", str(len(data) - start))
                    self.end_headers()
                    self.wfile.write(data[start:])
                    return
                self.send_response(200)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                n = server.cut.pop(name, None)
                self.wfile.write(data if n is None else data[:n])  # then the connection closes: a broken transfer

            def log_message(self, *args) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    s = Server()
    yield s
    s.close()


def run(argv, capsys):
    rc = commands.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def png(seed: int, w: int = 8, h: int = 4) -> bytes:
    img = np.random.default_rng(seed).integers(0, 255, (h, w), dtype=np.uint8)
    return cv2.imencode(".png", img)[1].tobytes()


def zip_bytes(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:  # stored: a changed byte is a changed member
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def tar_bytes(members: dict[str, bytes], mode: str = "w") -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode=mode) as tf:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    return buf.getvalue()


# --- a small KITTI release: sequences 00 and 01 of 3 frames of 8x4 pixels -------------------------------------

CALIB = "".join(f"{n}: " + " ".join(["1"] * 12) + "\n" for n in kitti_official.CALIB_NAMES)
POSES = "".join(f"1 0 0 0 0 1 0 0 0 0 1 {i}\n" for i in range(3))
TIMES = "0.0\n0.1\n0.2\n"


def kitti_archives() -> dict[str, bytes]:
    gray = {f"dataset/sequences/{s}/{cam}/{f:06d}.png": png(100 * int(s) + 10 * c + f)
            for s in ("00", "01") for c, cam in enumerate(kitti_official.CAMERAS) for f in range(3)}
    gray.update({f"dataset/sequences/{s}/times.txt": TIMES.encode() for s in ("00", "01")})
    gray["dataset/readme.txt"] = b"not read by the project"
    calib = {f"dataset/sequences/{s}/{n}": t.encode() for s in ("00", "01") for n, t in
             (("calib.txt", CALIB), ("times.txt", TIMES))}
    poses = {f"dataset/poses/{s}.txt": POSES.encode() for s in ("00", "01")}
    return {"data_odometry_gray.zip": zip_bytes(gray), "data_odometry_calib.zip": zip_bytes(calib),
            "data_odometry_poses.zip": zip_bytes(poses)}


@pytest.fixture
def small_kitti(monkeypatch, server):
    monkeypatch.setattr(kitti_official, "FRAMES", {"00": 3, "01": 3})
    monkeypatch.setattr(kitti_official, "IMAGE_SIZES", {"00": (8, 4), "01": (8, 4)})
    server.files.update(kitti_archives())
    return server


def test_fetch_survives_an_interrupted_transfer_and_extracts_only_what_is_read(small_kitti, tmp_path, capsys):
    server, root = small_kitti, tmp_path / "data" / "kitti_odometry"
    gray = server.files["data_odometry_gray.zip"]
    server.cut["data_odometry_gray.zip"] = len(gray) // 3
    rc, out, err = run(["fetch", "kitti", "--root", str(root), "--accept-terms", "--base-url", server.url], capsys)
    assert rc == 0, err
    # the broken transfer was resumed where it stopped, with a Range request, not downloaded again
    gets = [r for n, r in server.requests if n == "data_odometry_gray.zip"]
    assert gets == [None, f"bytes={len(gray) // 3}-"]
    assert "broke off" in out and "resuming" in out
    # the tree is the one the data module reads, with nothing that is not read
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert len(files) == 2 * 2 * 3 + 2 * 3 + 1  # images, calib/times/poses of both sequences, the marker
    assert "readme.txt" not in " ".join(files) and not (root / "dataset").exists()
    assert (root / "sequences/01/image_1/000002.png").read_bytes() == png(100 + 10 + 2)
    marker = json.loads((root / MARKER).read_text())
    assert {a["name"]: a["sha256"] for a in marker["archives"]} == {
        n: hashlib.sha256(b).hexdigest() for n, b in server.files.items()}
    assert all("no checksum published" in a["checked"] for a in marker["archives"])
    # no leftovers: no partial tree, the downloaded archives deleted
    assert sorted(p.name for p in root.parent.iterdir()) == ["kitti_odometry"]
    rc, out, _ = run(["check", "kitti", "--root", str(root), "--sequences", "00,01"], capsys)
    assert rc == 0 and "kitti: complete" in out
    # a second fetch finds the completed tree and does nothing
    n = len(server.requests)
    rc, out, _ = run(["fetch", "kitti", "--root", str(root), "--accept-terms", "--base-url", server.url], capsys)
    assert rc == 0 and "nothing to do" in out and len(server.requests) == n


def test_a_transfer_broken_too_often_is_kept_and_resumed_by_the_next_run(small_kitti, tmp_path, capsys, monkeypatch):
    server, root = small_kitti, tmp_path / "kitti"
    monkeypatch.setenv(BASE_URL_ENV, server.url)  # the mirror from the environment this time
    poses = server.files["data_odometry_poses.zip"]
    server.cut["data_odometry_poses.zip"] = 100
    rc, _, err = run(["fetch", "kitti", "--root", str(root), "--accept-terms", "--retries", "0"], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("error: ") and "broke off 1 times" in err and "run the command again to resume" in err
    part = tmp_path / ".kitti.downloads" / "data_odometry_poses.zip.part"
    assert part.stat().st_size == 100 and not root.exists()
    rc, _, err = run(["fetch", "kitti", "--root", str(root), "--accept-terms", "--retries", "0"], capsys)
    assert rc == 0, err
    assert server.requests[-1] == ("data_odometry_poses.zip", "bytes=100-")
    assert (root / "poses/00.txt").read_bytes() == POSES.encode()
    assert hashlib.sha256(poses).hexdigest() in (root / MARKER).read_text()


def test_a_damaged_zip_without_a_published_checksum_is_refused_on_extraction(small_kitti, tmp_path, capsys):
    server, root = small_kitti, tmp_path / "kitti"
    gray = server.files["data_odometry_gray.zip"]
    image = png(100 * 1 + 10 * 0 + 2)  # the data of member dataset/sequences/01/image_0/000002.png
    server.corrupt["data_odometry_gray.zip"] = gray.index(image) + len(image) // 2
    rc, out, err = run(["fetch", "kitti", "--root", str(root), "--accept-terms", "--base-url", server.url], capsys)
    assert rc == 2
    assert err.strip().splitlines() == [
        "error: data_odometry_gray.zip is damaged at dataset/sequences/01/image_0/000002.png (BadZipFile: Bad CRC-32 "
        "for file 'dataset/sequences/01/image_0/000002.png'); it was deleted: run the command again to download it "
        "anew"]
    assert not root.exists() and not (tmp_path / ".kitti.partial").exists()
    assert not list(tmp_path.rglob("data_odometry_gray.zip*"))


def test_licensed_sets_need_the_terms_accepted_or_the_users_archives(small_kitti, tmp_path, capsys):
    server, root = small_kitti, tmp_path / "kitti"
    rc, _, err = run(["fetch", "kitti", "--root", str(root), "--base-url", server.url], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "CC BY-NC-SA 3.0" in err and kitti_official.TERMS_URL in err and "--from-archives" in err
    assert server.requests == [] and not root.exists()
    # the archives the user downloaded: checked, extracted, and left where they are
    mine = tmp_path / "downloaded"
    mine.mkdir()
    for name, data in server.files.items():
        (mine / name).write_bytes(data)
    rc, _, err = run(["fetch", "kitti", "--root", str(root), "--from-archives", str(mine)], capsys)
    assert rc == 0, err
    assert server.requests == [] and sorted(p.name for p in mine.iterdir()) == sorted(server.files)
    assert (root / "sequences/00/calib.txt").read_text() == CALIB
    # a missing archive is named with where to get it
    rc, _, err = run(["fetch", "kitti", "--root", str(tmp_path / "k2"), "--from-archives",
                      str(mine / "data_odometry_gray.zip")], capsys)
    assert rc == 2 and "data_odometry_calib.zip (1 MB), data_odometry_poses.zip (4 MB) not found" in err
    # a root that fetch did not make is never written into
    (tmp_path / "mine_by_hand").mkdir()
    rc, _, err = run(["fetch", "kitti", "--root", str(tmp_path / "mine_by_hand"), "--from-archives", str(mine)], capsys)
    assert rc == 2 and "already exists and was not made by fetch" in err


# --- Imagenette: a checksum is known; FlyingThings3D: tar archives -------------------------------------------

def test_a_corrupted_archive_with_a_known_checksum_is_refused_with_one_line(server, tmp_path, capsys, monkeypatch):
    members = {f"imagenette2/{split}/{wnid}/{wnid}_{i}.JPEG": cv2.imencode(".jpg", np.full((6, 9, 3), i, np.uint8))[1]
               .tobytes() for split in ("train", "val") for wnid in imagenette_official.CLASSES[:2] for i in range(2)}
    members["imagenette2/noisy_imagenette.csv"] = b"path,noisy_labels_0\n"
    tgz = tar_bytes(members, "w:gz")
    server.files["imagenette2.tgz"] = tgz
    archive = dataclasses.replace(imagenette_official.ARCHIVES[0], md5=hashlib.md5(tgz).hexdigest(),
                                  checksum_source="the test")
    monkeypatch.setitem(commands.RELEASES, "imagenette",
                        dataclasses.replace(imagenette_official.RELEASE, archives=(archive,)))
    monkeypatch.setattr(imagenette_official, "CLASSES", imagenette_official.CLASSES[:2])
    monkeypatch.setattr(imagenette_official, "IMAGES", {"train": 4, "val": 4})
    server.corrupt["imagenette2.tgz"] = len(tgz) // 2
    root = tmp_path / "imagenette2"
    rc, _, err = run(["fetch", "imagenette", "--root", str(root), "--base-url", server.url], capsys)
    assert rc == 2
    assert err.strip().splitlines() == [
        f"error: imagenette2.tgz is damaged: its md5 is {hashlib.md5(_corrupted(tgz, len(tgz) // 2)).hexdigest()}, the test gives "
        f"{archive.md5}; it was deleted: run the command again to download it anew"]
    assert not root.exists() and not list(tmp_path.rglob("imagenette2.tgz"))
    server.corrupt.clear()  # the mirror is mended: the next run downloads it anew
    rc, _, err = run(["fetch", "imagenette", "--root", str(root), "--base-url", server.url], capsys)
    assert rc == 0, err
    assert sorted(p.relative_to(root).as_posix() for p in (root / "val").rglob("*.JPEG"))[0] == \
        f"val/{imagenette_official.CLASSES[0]}/{imagenette_official.CLASSES[0]}_0.JPEG"
    assert not (root / "noisy_imagenette.csv").exists()
    assert "md5 of the test" in (root / MARKER).read_text()


def test_flyingthings_from_tar_archives_keeps_the_letters_asked_for(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(flyingthings_official, "IMAGE_SIZE", (8, 4))
    frames, cams = {}, {}
    for split, scene in (("TRAIN", "A/0000"), ("TRAIN", "B/0001"), ("TEST", "A/0000")):
        for f in flyingthings_official.FRAMES:
            for k, view in enumerate(flyingthings_official.VIEWS):
                frames[f"frames_cleanpass/{split}/{scene}/{view}/{f:04d}.png"] = png(f + k)
        cams[f"camera_data/{split}/{scene}/camera_data.txt"] = "".join(
            f"Frame {f}\nL {' '.join(['1'] * 16)}\nR {' '.join(['1'] * 16)}\n" for f in flyingthings_official.FRAMES
        ).encode()
    mine = tmp_path / "downloaded"
    mine.mkdir()
    (mine / "flyingthings3d__frames_cleanpass.tar").write_bytes(tar_bytes(frames))
    (mine / "flyingthings3d__camera_data.tar").write_bytes(tar_bytes(cams))
    root = tmp_path / "flyingthings3d"
    rc, out, err = run(["fetch", "flyingthings", "--root", str(root), "--from-archives", str(mine), "--letters", "A"],
                       capsys)
    assert rc == 0, err
    assert sorted(p.name for p in (root / "frames_cleanpass/TRAIN").iterdir()) == ["A"]
    assert len(list(root.rglob("*.png"))) == 2 * 10 * 2 and len(list(root.rglob("camera_data.txt"))) == 2

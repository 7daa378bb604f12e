"""Downloading and unpacking archives: resumed transfers (HTTP ``Range``), size and checksum checks, safe extraction.

The steps of :func:`geo_transfer.data.commands.fetch.fetch` (see its module docstring for the whole command).
"""

from __future__ import annotations

import hashlib
import http.client
import logging
import os
import shutil
import socket
import tarfile
import time
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from urllib.error import HTTPError, URLError
from urllib.request import Request, urlopen

from tqdm import tqdm

from geo_transfer.data.commands.check import human_bytes
from geo_transfer.data.commands.release import Archive
from geo_transfer.errors import DataError

log = logging.getLogger(__name__)

CHUNK = 1 << 20


class DamagedArchive(DataError):
    """An archive that fails its own integrity checks while it is extracted."""


class _Interrupted(Exception):
    """A transfer that ended before the announced size."""


def _bar(total: int | None, initial: int, desc: str) -> tqdm:
    # progress bars on a terminal only: in a job's log they would be noise (a line per step is printed instead)
    return tqdm(total=total, initial=initial, desc=desc, unit="B", unit_scale=True, unit_divisor=1024, disable=None)


def _total_from_range(header: str | None) -> tuple[int | None, int | None]:
    """``(start, total)`` of a ``Content-Range: bytes start-end/total`` header."""
    if not header or not header.startswith("bytes "):
        return None, None
    span, _, total = header[6:].partition("/")
    start = span.split("-")[0]
    return (int(start) if start.isdigit() else None), (int(total) if total.isdigit() else None)


def download(url: str, dest: Path, size: int | None = None, retries: int = 5, timeout: float = 60.0,
             backoff_s: float = 1.0) -> Path:
    """Download ``url`` to ``dest``, resuming from ``dest.part`` where an earlier transfer broke off.

    A transfer that breaks off is resumed with an HTTP ``Range`` request, up to ``retries`` times in a row (waiting
    ``backoff_s``, doubled each time, at most 30 s); a server that ignores ``Range`` sends the whole file again.

    Args:
        url: ``http(s)://`` address.
        dest: the file to write; it appears only when complete.
        size: bytes expected (``None``: the size the server announces).
        retries: resumptions after the first attempt.
        timeout: seconds a connection may stay silent.

    Raises:
        DataError: the host cannot be reached (no internet), the server refuses the file, announces another size,
            or the transfer broke off more than ``retries`` times (the bytes so far are kept: run again to resume).
    """
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_name(dest.name + ".part")
    if dest.is_file() and (size is None or dest.stat().st_size == size):
        return dest
    failures = 0
    while True:
        have = part.stat().st_size if part.exists() else 0
        headers = {"User-Agent": "geo_transfer-fetch"}
        if have:
            headers["Range"] = f"bytes={have}-"
        try:
            with urlopen(Request(url, headers=headers), timeout=timeout) as resp:
                total = None
                if have and resp.status == 206:
                    start, total = _total_from_range(resp.headers.get("Content-Range"))
                    if start != have:  # not the range asked for: start again
                        part.unlink()
                        raise _Interrupted(f"the server sent bytes from {start}, not from {have}")
                else:  # 200: the whole file (the server ignores Range)
                    have = 0
                    length = resp.headers.get("Content-Length")
                    total = int(length) if length and length.isdigit() else None
                if size is not None and total is not None and total != size:
                    raise DataError(f"{url}: the server announces {total} bytes, but {dest.name} has {size}; "
                                    "is this the right address (--base-url)?")
                if have:
                    print(f"  resuming {dest.name} at {human_bytes(have)} of {human_bytes(total or 0)}", flush=True)
                with open(part, "ab" if have else "wb") as f, _bar(total, have, dest.name) as bar:
                    while chunk := resp.read(CHUNK):
                        f.write(chunk)
                        bar.update(len(chunk))
                got = part.stat().st_size
                if total is not None and got != total:
                    if got > total:
                        part.unlink()
                    raise _Interrupted(f"{got} of {total} bytes")
            os.replace(part, dest)
            return dest
        except HTTPError as e:
            if e.code == 416 and have:  # nothing left to send: the part may be whole
                _, total = _total_from_range(e.headers.get("Content-Range"))
                if total == have and (size is None or size == have):
                    os.replace(part, dest)
                    return dest
                part.unlink()  # longer than the file: start again
                error = f"HTTP 416: {have} bytes kept, the file has {total}"
            elif e.code < 500:
                raise DataError(f"{url}: HTTP {e.code} {e.reason}; the archive is not there (is --base-url right?)"
                                ) from None
            else:
                error = f"HTTP {e.code} {e.reason}"
        except URLError as e:
            if _offline(e):
                raise DataError(f"cannot reach {url} ({e.reason}): fetching needs the internet; download the "
                                "archives on a machine that has it and pass them with --from-archives") from None
            error = str(e.reason)
        except (_Interrupted, http.client.HTTPException, ConnectionError, TimeoutError) as e:
            error = f"{type(e).__name__}: {e}"
        failures += 1
        kept = part.stat().st_size if part.exists() else 0
        if failures > retries:
            raise DataError(f"{url}: the transfer broke off {failures} times (last: {error}); {human_bytes(kept)} "
                            f"are kept in {part}: run the command again to resume")
        print(f"  transfer of {dest.name} broke off at {human_bytes(kept)} ({error}); resuming "
              f"({failures} of {retries})", flush=True)
        time.sleep(min(30.0, backoff_s * 2 ** (failures - 1)))


def _offline(e: URLError) -> bool:
    """A name that does not resolve or a network that is unreachable: no retry will help."""
    reason = e.reason
    return isinstance(reason, socket.gaierror) or (isinstance(reason, OSError) and reason.errno in (101, 113))


def file_digests(path: Path) -> dict[str, str]:
    """``{"md5": ..., "sha256": ...}`` of a file, read once."""
    md5, sha = hashlib.md5(), hashlib.sha256()
    with open(path, "rb") as f, _bar(path.stat().st_size, 0, f"checking {path.name}") as bar:
        while chunk := f.read(CHUNK):
            md5.update(chunk)
            sha.update(chunk)
            bar.update(len(chunk))
    return {"md5": md5.hexdigest(), "sha256": sha.hexdigest()}


def fix_hint(downloaded: bool) -> str:
    """What to do about a damaged archive: fetch it anew (``downloaded``) or replace the user's copy."""
    return ("it was deleted: run the command again to download it anew" if downloaded else
            "replace it with a complete copy from the publisher")


def verify(path: Path, archive: Archive, downloaded: bool) -> dict:
    """Check an archive against its size and checksum where a source gives them; its record for the marker.

    Raises:
        DataError: the size or checksum differs (a downloaded file is deleted, so the next run fetches it anew).
    """
    size = path.stat().st_size
    fix = fix_hint(downloaded)
    if archive.size is not None and size != archive.size:
        if downloaded:
            path.unlink()
        raise DataError(f"{path.name} has {size} bytes but should have {archive.size}: it is damaged; {fix}")
    digests = file_digests(path)
    if archive.md5 is not None and digests["md5"] != archive.md5.lower():
        if downloaded:
            path.unlink()
        raise DataError(f"{path.name} is damaged: its md5 is {digests['md5']}, {archive.checksum_source or 'the source'}"
                        f" gives {archive.md5}; {fix}")
    checked = (f"md5 of {archive.checksum_source}" if archive.md5 else
               "no checksum published: sha256 recorded, archive CRCs checked on extraction")
    return {"name": archive.name, "bytes": size, "sha256": digests["sha256"], "md5": digests["md5"], "checked": checked}


# --- extraction ---------------------------------------------------------------------------------------------


def _safe(rel: str) -> str:
    parts = Path(rel).parts
    if Path(rel).is_absolute() or ".." in parts or not parts:
        raise DataError(f"archive member path {rel!r} leaves the tree; refusing to extract it")
    return rel


def extract(path: Path, into: Path, select: Callable[[str], str | None]) -> int:
    """Extract the members ``select`` keeps (mapped to paths under ``into``); the number of files written.

    Raises:
        DataError: the file is not a zip or tar archive, or is damaged (a bad CRC, a truncated stream); the message
            names the archive and the member.
    """
    written = 0
    member = None
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as zf:
                infos = zf.infolist()
                for info in tqdm(infos, desc=f"extracting {path.name}", unit="file", disable=None):
                    rel = None if info.is_dir() else select(info.filename)
                    if rel is None:
                        continue
                    member = info.filename
                    dest = into / _safe(rel)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    with zf.open(info) as src, open(dest, "wb") as dst:  # zipfile checks each member's CRC
                        shutil.copyfileobj(src, dst, CHUNK)
                    written += 1
        elif tarfile.is_tarfile(path):
            with tarfile.open(path, "r:*") as tf, tqdm(desc=f"extracting {path.name}", unit="file", disable=None) as bar:
                for info in tf:
                    bar.update()
                    rel = select(info.name) if info.isfile() else None
                    if rel is None:
                        continue
                    member = info.name
                    dest = into / _safe(rel)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    with tf.extractfile(info) as src, open(dest, "wb") as dst:
                        shutil.copyfileobj(src, dst, CHUNK)
                    written += 1
        else:
            raise DamagedArchive(f"{path.name} is neither a zip nor a tar archive: it is damaged or not the file expected")
    except (zipfile.BadZipFile, tarfile.TarError, EOFError, zlib.error, OSError) as e:
        if isinstance(e, DataError):
            raise
        at = f" at {member}" if member else ""
        raise DamagedArchive(f"{path.name} is damaged{at} ({type(e).__name__}: {e})") from None
    return written

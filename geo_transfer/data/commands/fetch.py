"""Getting a data set onto disk: ``python -m geo_transfer.data fetch <kitti|flyingthings|imagenette> --root DIR``.

Only the archives the project reads are fetched (each data set's :class:`Release`, beside its reader). A download
resumes where it broke off (HTTP ``Range``, within one command and across commands: the bytes so far are kept in
``<archive>.part``), is checked against the size the server announces and the size and checksum where a source
gives them (the sha256 of every archive is recorded either way), and is then extracted, only the members the data
modules read, into a temporary sibling ``.<root>.partial`` of the root. That tree is checked like
``python -m geo_transfer.data check`` does, gets a completion marker (:data:`MARKER`: what was fetched, from where,
with its checksums) and only then is renamed to the root, so a root that exists is complete. Data sets behind a
licence page are fetched only with ``--accept-terms`` (after reading them) or from the archives the user
downloaded (``--from-archives``).

Data modules never download anything: fetching is this explicit step.
"""

from __future__ import annotations

import hashlib
import http.client
import json
import logging
import os
import shutil
import socket
import tarfile
import time
import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.error import HTTPError, URLError
from urllib.request import Request, urlopen

from tqdm import tqdm

from geo_transfer.data.commands.check import Report, human_bytes
from geo_transfer.data.pairs.build_lock import BuildLock
from geo_transfer.errors import DataError

log = logging.getLogger(__name__)

#: Completion marker written into a fetched tree (the last file written before the tree is renamed into place).
MARKER = ".geo_transfer_fetch.json"
#: Environment variable of a mirror that serves the archives under their file names (``--base-url`` wins).
BASE_URL_ENV = "GEO_TRANSFER_FETCH_BASE_URL"
CHUNK = 1 << 20


@dataclass(frozen=True)
class Archive:
    """One archive of a release.

    Attributes:
        name: its file name.
        url: where the publisher serves it.
        size: its size in bytes, where a source gives it exactly (``None``: the server's announced size is checked).
        md5: its MD5, where a source gives it.
        checksum_source: who gives ``md5`` (named in messages).
        approx: the size as the publisher's page states it, e.g. ``"22 GB"`` (for messages only).
    """

    name: str
    url: str
    size: int | None = None
    md5: str | None = None
    checksum_source: str | None = None
    approx: str = ""


@dataclass(frozen=True)
class Release:
    """What ``fetch`` gets for one data set.

    Attributes:
        name: the data set's name on the command line (``kitti``).
        title: for messages.
        folder: the default root's name under ``paths.data_dir`` (as in ``conf/data/<name>.yaml``).
        archives: the archives, extracted in this order (a later one's files replace an earlier one's).
        terms: what the user accepts, and where.
        terms_url: the publisher's page.
        must_accept: downloads need ``--accept-terms`` (else only ``--from-archives``).
        member: ``member(archive member name, options) -> path under the root``, or ``None`` for what the project
            does not read.
        check: ``check(root, options) -> Report`` of an extracted tree.
    """

    name: str
    title: str
    folder: str
    archives: tuple[Archive, ...]
    terms: str
    terms_url: str
    must_accept: bool
    member: Callable[[str, Mapping], str | None] | None = None
    check: Callable[[Path, Mapping], Report] | None = None


# --- download -----------------------------------------------------------------------------------------------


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


def _fix(downloaded: bool) -> str:
    return ("it was deleted: run the command again to download it anew" if downloaded else
            "replace it with a complete copy from the publisher")


def verify(path: Path, archive: Archive, downloaded: bool) -> dict:
    """Check an archive against its size and checksum where a source gives them; its record for the marker.

    Raises:
        DataError: the size or checksum differs (a downloaded file is deleted, so the next run fetches it anew).
    """
    size = path.stat().st_size
    fix = _fix(downloaded)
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


# --- the command --------------------------------------------------------------------------------------------


def read_marker(root: Path) -> dict | None:
    """The completion marker of a fetched tree (``None`` if there is none)."""
    path = Path(root) / MARKER
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def find_archives(release: Release, given: Sequence[str | Path]) -> dict[str, Path]:
    """``{archive name: file}`` from ``--from-archives`` (folders searched by file name, or the files).

    Raises:
        DataError: an archive of the release is not among them (the message lists what to download, and where).
    """
    found: dict[str, Path] = {}
    for item in map(Path, given):
        item = item.expanduser()
        if item.is_dir():
            found.update({a.name: item / a.name for a in release.archives if (item / a.name).is_file()})
        elif item.is_file():
            if item.name in {a.name for a in release.archives}:
                found[item.name] = item
        else:
            raise DataError(f"--from-archives {item}: no such file or folder")
    missing = [a for a in release.archives if a.name not in found]
    if missing:
        names = ", ".join(f"{a.name}{f' ({a.approx})' if a.approx else ''}" for a in missing)
        raise DataError(f"--from-archives: {names} not found in {', '.join(map(str, given))}; download "
                        f"{'it' if len(missing) == 1 else 'them'} from {release.terms_url}")
    return found


def fetch(
    release: Release,
    root: str | Path,
    options: Mapping | None = None,
    *,
    from_archives: Sequence[str | Path] | None = None,
    accept_terms: bool = False,
    base_url: str | None = None,
    downloads: str | Path | None = None,
    keep_archives: bool = False,
    retries: int = 5,
    backoff_s: float = 1.0,
) -> Report:
    """Fetch ``release`` into ``root`` (module docstring); returns the check of the tree.

    Args:
        release: what to fetch.
        root: the tree to create (must not exist, unless an earlier fetch completed it).
        options: passed to ``release.member`` and ``release.check`` (e.g. ``sequences``, ``letters``).
        from_archives: folders or files holding archives the user downloaded (nothing is downloaded then).
        accept_terms: the user has read and accepts ``release.terms`` (needed to download a licensed set).
        base_url: a mirror serving the archives under their file names (also :data:`BASE_URL_ENV`).
        downloads: where archives are downloaded (default ``.<root>.downloads`` beside the root).
        keep_archives: keep downloaded archives after a successful fetch (they are deleted otherwise).

    Raises:
        DataError: the terms were not accepted, a download or an archive failed its checks, or the extracted tree
            misses something a grid needs; one line says which and what to do.
    """
    options = dict(options or {})
    root = Path(root).expanduser().absolute()
    base_url = base_url or os.environ.get(BASE_URL_ENV) or None
    if not root.exists() and release.must_accept and not from_archives and not accept_terms:
        names = ", ".join(f"{a.name}{f' ({a.approx})' if a.approx else ''}" for a in release.archives)
        raise DataError(f"{release.terms}. Accept the terms there, then either download {names} and run "
                        f"`python -m geo_transfer.data fetch {release.name} --root {root} --from-archives DIR`, or run "
                        "again with --accept-terms to download them here")
    root.parent.mkdir(parents=True, exist_ok=True)
    lock_path = root.with_name(f".{root.name}.fetch.lock")
    with BuildLock(lock_path, what=f"the fetch of {root}"):  # one fetch of a root at a time
        marker = read_marker(root)
        if root.exists():
            if marker and marker.get("dataset") == release.name:
                print(f"{root} already holds {release.title} (fetched {marker.get('fetched_at')}); nothing to do")
                return release.check(root, options)
            raise DataError(f"--root {root} already exists and was not made by fetch (no {MARKER} in it): check it "
                            f"with `python -m geo_transfer.data check {release.name} --root {root}`, or give a new "
                            "--root")
        if not release.must_accept:
            print(f"{release.title}: {release.terms}")
        report = _fetch_locked(release, root, options, from_archives, base_url, downloads, keep_archives, retries,
                               backoff_s)
        lock_path.unlink(missing_ok=True)  # the root now exists: a fetch waiting on this lock finds it complete
        return report


def _fetch_locked(release, root, options, from_archives, base_url, downloads, keep_archives, retries, backoff_s):
    records, files = [], {}
    if from_archives:
        files = find_archives(release, from_archives)
        for a in release.archives:
            print(f"checking {files[a.name]}", flush=True)
            records.append({**verify(files[a.name], a, downloaded=False), "source": str(files[a.name])})
    else:
        folder = Path(downloads).expanduser() if downloads else root.with_name(f".{root.name}.downloads")
        for a in release.archives:
            url = f"{base_url.rstrip('/')}/{a.name}" if base_url else a.url
            print(f"downloading {a.name}{f' ({a.approx})' if a.approx else ''} from {url}", flush=True)
            files[a.name] = download(url, folder / a.name, a.size, retries=retries, backoff_s=backoff_s)
            records.append({**verify(files[a.name], a, downloaded=True), "source": url})
    partial = root.with_name(f".{root.name}.partial")
    if partial.exists():  # left by an interrupted fetch: never trusted
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    try:
        for a, record in zip(release.archives, records, strict=True):
            try:
                n = extract(files[a.name], partial, lambda m: release.member(m, options))
            except DamagedArchive as e:
                if not from_archives:
                    files[a.name].unlink(missing_ok=True)
                raise DamagedArchive(f"{e}; {_fix(not from_archives)}") from None
            if n == 0:
                raise DataError(f"{files[a.name]} holds none of the files of {release.title} that the project reads: "
                                "is it the right archive?")
            record["files_extracted"] = n
            print(f"extracted {n} files from {a.name}", flush=True)
        report = release.check(partial, options)
        report.root = root
        if report.blocking:
            print(report.table())
            first = report.blocking[0]
            raise DataError(f"the archives of {release.title} lack what a grid needs: {first.item}: {first.found} "
                            f"(expected {first.expected}); nothing was put at {root}")
        record = {"dataset": release.name, "title": release.title,
                  "fetched_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "options": options, "archives": records,
                  "files": report.files, "bytes": report.bytes}
        tmp = partial / f"{MARKER}.tmp"
        tmp.write_text(json.dumps(record, indent=2) + "\n")
        os.replace(tmp, partial / MARKER)
        os.rename(partial, root)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if not from_archives and not keep_archives:
        for a in release.archives:
            files[a.name].unlink(missing_ok=True)
        with_name = files[release.archives[0].name].parent
        if with_name.is_dir() and not any(with_name.iterdir()):
            with_name.rmdir()
    print(f"{release.title} is complete at {root}: {report.files} files, {human_bytes(report.bytes)}"
          f" (checksums in {root / MARKER})")
    return report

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

import json
import logging
import os
import shutil
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from geo_transfer.data.commands.check import Report, human_bytes
from geo_transfer.data.commands.download import DamagedArchive, download, extract, fix_hint, verify
from geo_transfer.data.commands.release import Release
from geo_transfer.data.pairs.build_lock import BuildLock
from geo_transfer.errors import DataError

log = logging.getLogger(__name__)

#: Completion marker written into a fetched tree (the last file written before the tree is renamed into place).
MARKER = ".geo_transfer_fetch.json"
#: Environment variable of a mirror that serves the archives under their file names (``--base-url`` wins).
BASE_URL_ENV = "GEO_TRANSFER_FETCH_BASE_URL"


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
                raise DamagedArchive(f"{e}; {fix_hint(not from_archives)}") from None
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

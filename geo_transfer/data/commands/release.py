"""What ``fetch`` gets for a data set: its :class:`Release` (terms, archives, which members the project reads).

Each data set describes its official release beside its reader (``geo_transfer/data/<name>/<name>_official.py``);
:mod:`geo_transfer.data.commands.fetch` gets it onto disk and :mod:`geo_transfer.data.commands.check` checks it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from geo_transfer.data.commands.check import Report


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

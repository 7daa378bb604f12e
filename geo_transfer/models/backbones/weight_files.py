"""A weight file on disk: where it lies, its sha256, its safetensors layout, its provenance record and the checks
against it, and the errors a weight file gives.

Every weight file this project makes (downloaded from the hub, or converted from a package) gets a provenance
record beside it (``<file>.provenance.json``: :func:`write_provenance`); :func:`verify_weights` checks a file
against its record before it is loaded, so a truncated file, another architecture's tensors or other content
under the right name stop a run with one line naming the file and the command that makes it again.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

from geo_transfer.errors import GeoTransferError
from geo_transfer.models.backbones.registry import get_spec

_logger = logging.getLogger(__name__)


class WeightsNotFoundError(GeoTransferError, FileNotFoundError):
    """A pretrained backbone was requested but its weight file is missing and cannot be downloaded (a user error:
    one ``error:`` line; still a ``FileNotFoundError`` for callers that catch that)."""


class WeightsMismatchError(GeoTransferError):
    """A weight file that is not what it claims: truncated or damaged, another architecture's tensors, or content
    other than its provenance record says (:func:`verify_weights`); the message names the file and the command
    that makes it again."""


class WeightsDownloadError(GeoTransferError):
    """The hub answered a weight download with an error (repository or file not found, authentication,
    server error); the message names the backbone, the repository and the fix."""


class HubUnreachableError(GeoTransferError, ConnectionError):
    """Weights must be downloaded but the hub cannot be reached (``HF_HUB_OFFLINE`` set, or no network); the
    message names the file and where to put it. Still a ``ConnectionError`` for callers that catch that."""


def weight_file(name: str) -> str:
    """The file name of backbone ``name``'s local weights inside the weights folder: ``<name>.safetensors``."""
    get_spec(name)
    return f"{name}.safetensors"


def weights_path(name: str, weights_dir: str | os.PathLike) -> Path:
    """Where backbone ``name``'s weights are read from and written to: ``{weights_dir}/<name>.safetensors``."""
    return Path(weights_dir) / weight_file(name)


def sha256_of(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


PROVENANCE_SUFFIX = ".provenance.json"


def provenance_path(weights: str | os.PathLike) -> Path:
    """The provenance record beside a weight file: ``<file>.provenance.json``."""
    weights = Path(weights)
    return weights.with_name(weights.name + PROVENANCE_SUFFIX)


def remake_command(name: str, weights_dir: str | os.PathLike) -> str:
    """The command that makes backbone ``name``'s weight file again (it replaces a file that fails its check)."""
    return f"python -m geo_transfer.models.backbones download --dir {weights_dir} {name}"


def safetensors_layout(path: str | os.PathLike) -> dict[str, tuple[str, tuple[int, ...]]]:
    """``{tensor: (dtype, shape)}`` of a safetensors file, from its header alone, checking that the file holds
    every byte the header announces.

    Raises:
        WeightsMismatchError: not a safetensors file, or truncated (the message names the file).
    """
    path = Path(path)
    size = path.stat().st_size
    try:
        with open(path, "rb") as f:
            n = int.from_bytes(f.read(8), "little")
            if not 0 < n <= size - 8:
                raise ValueError(f"a header of {n} bytes in a file of {size}")
            header = json.loads(f.read(n))
        header.pop("__metadata__", None)
        layout = {k: (str(v["dtype"]), tuple(int(d) for d in v["shape"])) for k, v in header.items()}
        end = max((int(v["data_offsets"][1]) for v in header.values()), default=0)
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise WeightsMismatchError(f"weight file {path} cannot be read as safetensors ({e})") from None
    if 8 + n + end > size:
        raise WeightsMismatchError(f"weight file {path} is truncated: {size} bytes, its header announces "
                                   f"{8 + n + end}")
    return layout


def _layout_sha256(layout: dict[str, tuple[str, tuple[int, ...]]]) -> str:
    text = "\n".join(f"{k} {dtype} {list(shape)}" for k, (dtype, shape) in sorted(layout.items()))
    return hashlib.sha256(text.encode()).hexdigest()


def save_safetensors(tensors: dict, path: Path, metadata: dict[str, str] | None = None) -> None:
    """Write ``tensors`` to ``path`` as safetensors, atomically (parallel ranks may race), with the permissions of
    any other output: safetensors creates its file 0600, and a weights folder shared by a group must stay readable
    to it, so the file gets ``0666`` less the umask."""
    from safetensors.torch import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        save_file(tensors, str(tmp), metadata=metadata)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_provenance(path: Path, name: str, source: str, source_sha256: str | None = None,
                     weights_dir: str | os.PathLike | None = None) -> dict:
    """Write the provenance record of a weight file that was just made (converted or downloaded).

    The record (JSON, beside the file: :func:`provenance_path`) holds the backbone and model id, the file's
    sha256, size and tensor layout (the sha256 of its sorted tensor names, dtypes and shapes), where it was made
    from (``source``, ``source_sha256``) and the command that makes it again. :func:`verify_weights` checks a file
    against it before loading.
    """
    path = Path(path)
    spec = get_spec(name)
    layout = safetensors_layout(path)
    record = {"backbone": name, "model_id": spec.model_id, "file": path.name, "sha256": sha256_of(path),
              "bytes": path.stat().st_size, "tensors": len(layout), "layout_sha256": _layout_sha256(layout),
              "source": source, "source_sha256": source_sha256,
              "made_by": remake_command(name, weights_dir if weights_dir is not None else path.parent)}
    target = provenance_path(path)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    os.replace(tmp, target)
    return record


def read_provenance(path: str | os.PathLike) -> dict | None:
    """The provenance record of a weight file, or ``None`` when it has none (or an unreadable one)."""
    try:
        record = json.loads(provenance_path(path).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and isinstance(record.get("sha256"), str) else None


def verify_weights(name: str, path: str | os.PathLike, weights_dir: str | os.PathLike) -> str:
    """Check that a weight file is what it claims before it is loaded; returns its sha256.

    Truncated or damaged (its safetensors header, or the bytes the header announces), another architecture's
    tensors (its layout differs from its record's), or content other than its record's (the sha256 differs, e.g.
    a random initialization under the right name) are refused. A file without a record (made before records
    were written, or put there by hand) is loaded with a warning, since nothing says what it should hold; a
    checkpoint's own sha256 still goes into ``metrics.json``.

    Raises:
        WeightsMismatchError: naming the file, what is wrong, and :func:`remake_command`.
    """
    path = Path(path)
    again = f"; make it again with `{remake_command(name, weights_dir)}`"
    try:
        layout = safetensors_layout(path) if path.suffix == ".safetensors" else None
    except WeightsMismatchError as e:
        raise WeightsMismatchError(f"{e}{again}") from None
    digest = sha256_of(path)
    record = read_provenance(path)
    if record is None:
        _logger.warning("%s has no provenance record (%s): it cannot be checked against what it was made from; "
                        "`%s --force` makes it again with one", path, provenance_path(path).name,
                        remake_command(name, weights_dir))
        return digest
    if record.get("backbone") not in (None, name):
        raise WeightsMismatchError(f"weight file {path} was made for backbone {record.get('backbone')!r}, not "
                                   f"{name!r} ({provenance_path(path).name}){again}")
    if digest != record["sha256"]:
        if layout is not None and record.get("layout_sha256") not in (None, _layout_sha256(layout)):
            what = (f"holds the tensors of another architecture ({len(layout)} tensors; its record says "
                    f"{record.get('tensors')} of {record.get('model_id')})")
        else:
            what = (f"is not the file its record describes (sha256 {digest[:12]}..., recorded "
                    f"{record['sha256'][:12]}...: same tensors, other values)")
        raise WeightsMismatchError(f"weight file {path} {what}, made from {record.get('source')}{again}")
    return digest

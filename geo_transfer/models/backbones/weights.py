"""Finding and fetching a backbone's weights: the local file, the model hub, the packaged weights, and the record
of where a run's weights came from (``metrics.json``).

Pretrained weights are offline-first: each backbone reads one local file, ``{weights_dir}/{name}.safetensors``,
through its library's own loader (timm ``pretrained_cfg_overlay=dict(file=...)``, open_clip
``create_model(arch, pretrained=<path>)``). ``python -m geo_transfer.models.backbones download`` (the Makefile's
``weights`` target) writes those files on a machine with network access; without one, a missing file is one
``error:`` line naming it and the command that fetches it, at once (no retries).
"""

from __future__ import annotations

import logging
import os
import socket
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlparse

from torch import nn

import geo_transfer.models.backbones.libraries as libraries
from geo_transfer.models.backbones.packaged import PACKAGED_WEIGHTS, convert_packaged_weights
from geo_transfer.models.backbones.registry import get_spec, tagged
from geo_transfer.models.backbones.weight_files import (
    HubUnreachableError,
    WeightsDownloadError,
    WeightsMismatchError,
    WeightsNotFoundError,
    read_provenance,
    save_safetensors,
    sha256_of,
    verify_weights,
    weights_path,
    write_provenance,
)

if TYPE_CHECKING:
    from geo_transfer.models.backbones.adapters import Backbone

_logger = logging.getLogger(__name__)

_HUB_PROBE_TIMEOUT_S = 2.0


def weights_source(name: str) -> str:
    """Where ``download`` gets backbone ``name``'s weights, for messages, ``list`` and provenance records:
    ``package:<distribution> (offline)``, ``hf-hub:<repo>`` (timm) or ``open_clip:<arch>/<tag> (hf-hub:<repo>)``,
    the repository read from the library's pretrained config."""
    spec = get_spec(name)
    if name in PACKAGED_WEIGHTS:
        return f"package:{PACKAGED_WEIGHTS[name].distribution} (offline)"
    if spec.library == "timm":
        return f"hf-hub:{spec.facts['hf_hub']}"
    return f"open_clip:{spec.model_id}/{spec.pretrained_tag} (hf-hub:{spec.facts['hf_hub']})"


def _download_error(name: str, error: Exception) -> WeightsDownloadError:
    """One line for a failed hub download: what failed, where, and what to do about it."""
    from huggingface_hub.errors import (
        EntryNotFoundError,
        GatedRepoError,
        LocalEntryNotFoundError,
        RepositoryNotFoundError,
    )

    chain = [error]  # the libraries re-raise hub errors as their own (open_clip: FileNotFoundError)
    while (nxt := chain[-1].__cause__ or chain[-1].__context__) is not None and len(chain) < 10:
        chain.append(nxt)
    status = next((s for e in chain if (s := getattr(getattr(e, "response", None), "status_code", None))), None)
    kinds = tuple(chain)
    detail = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    auth = "log in with `huggingface-cli login` or set HF_TOKEN"
    if any(isinstance(e, GatedRepoError) for e in kinds):
        fix = f"the hub refused access: {auth}, and accept the model's terms on its page"
    elif status == 404 or any(isinstance(e, RepositoryNotFoundError | EntryNotFoundError)
                              and not isinstance(e, LocalEntryNotFoundError) for e in kinds):
        fix = ("the repository or file is not on the hub (HF_ENDPOINT="
               f"{os.environ.get('HF_ENDPOINT', 'https://huggingface.co')}); check the endpoint and the registry "
               f"entry, or {auth} if the repository is private")
    elif status in (401, 403):
        fix = f"the hub refused access: {auth}"
    elif status is not None and status >= 500:
        fix = "the hub had a server error: run the download again later (weights already saved are kept)"
    else:
        fix = "check the network and HF_ENDPOINT, then run the download again (weights already saved are kept)"
    return WeightsDownloadError(f"downloading weights for backbone {name!r} from {weights_source(name)} failed: {fix} "
                                f"[{type(error).__name__}: {detail}]")


def _hub_reachable() -> bool:
    """Whether the model hub can be reached: False when ``HF_HUB_OFFLINE`` is set, else a 2 s socket probe."""
    if os.environ.get("HF_HUB_OFFLINE", "").strip().upper() in {"1", "ON", "YES", "TRUE"}:
        return False
    endpoint = urlparse(os.environ.get("HF_ENDPOINT", "https://huggingface.co"))
    port = endpoint.port or (443 if endpoint.scheme == "https" else 80)
    try:
        with socket.create_connection((endpoint.hostname, port), timeout=_HUB_PROBE_TIMEOUT_S):
            return True
    except OSError:
        return False


def _fetch_hint(name: str, weights_dir: str | os.PathLike) -> str:
    return (f"fetch it with `make weights` or `python -m geo_transfer.models.backbones download --dir {weights_dir} "
            f"{name}` on a machine with network access")


def _save_state_dict(model: nn.Module, path: Path) -> None:
    """Write ``model.state_dict()`` to ``path`` as safetensors, atomically (parallel ranks may race)."""
    # Clones give every tensor its own storage, which safetensors requires.
    save_safetensors({k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}, path)


def weights_record(backbone: Backbone, checkpoint: str | os.PathLike | None = None) -> dict[str, str | None]:
    """Where a backbone's weights came from, for ``metrics.json``.

    Args:
        backbone: the built backbone.
        checkpoint: a training checkpoint the whole network was then loaded from (cross-domain ``init_ckpt``,
            evaluation ``ckpt_path``); it is the weights' source instead of the backbone's own file.

    Returns:
        ``{"file", "sha256"}``, plus ``"converted_from"`` (``<distribution>/<file in package> sha256=<hex>``) for
        weights converted from a package. ``file`` and ``sha256`` are None for a random initialization.
    """
    path = checkpoint if checkpoint is not None else getattr(backbone, "weights_file", None)
    known = getattr(backbone, "weights_sha256", None) if checkpoint is None else None
    record: dict[str, str | None] = {"file": str(Path(path).resolve()) if path else None,
                                     "sha256": (known or sha256_of(path)) if path else None}
    if path and str(path).endswith(".safetensors"):
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        if "converted_from" in meta:
            record["converted_from"] = meta["converted_from"]
        provenance = read_provenance(path)
        if provenance is not None:  # checked against the file before loading (verify_weights)
            record["source"] = provenance.get("source")
    return record


def _keep_present(name: str, path: Path, weights_dir: str | os.PathLike, force: bool) -> bool:
    """Whether ``download`` keeps a weight file already there: it passes its check (:func:`verify_weights`), or
    has no record but a readable header (made before records were written); ``force`` fetches it anyway."""
    if force:
        _logger.info("%s: %s present, fetched again (--force)", name, path)
        return False
    try:
        if read_provenance(path) is None and name in PACKAGED_WEIGHTS:
            raise WeightsMismatchError(f"{path} has no provenance record")
        verify_weights(name, path, weights_dir)
    except WeightsMismatchError as e:
        _logger.warning("%s: %s; made again", name, str(e).split("; make it again")[0])
        return False
    _logger.info("%s: %s already present", name, path)
    return True


def download_weights(names: list[str] | None = None, weights_dir: str | os.PathLike = "weights",
                     force: bool = False) -> list[Path]:
    """Fetch pretrained weights from the hub and save each as ``{weights_dir}/{name}.safetensors``.

    Backbones in :data:`PACKAGED_WEIGHTS` are converted from their installed package instead, with no network.

    The file holds the library model's full state dict as released (timm model with its classifier, whole
    open_clip CLIP model), which is what the library loaders read back. Files already present are kept.

    Args:
        names: registry names; None or empty fetches the paper's seven backbones.
        weights_dir: folder for the weight files (created if missing).

    Each file gets its provenance record (:func:`write_provenance`). A file already present is kept when it passes
    its check; one that fails it (truncated, another architecture's, other content than its record) is made again,
    and so is every file with ``force``.

    Returns:
        The paths of the weight files, in the order of ``names``.
    """
    names = list(names) if names else list(tagged("paper"))
    for name in names:
        get_spec(name)
    paths = []
    for name in names:
        path = weights_path(name, weights_dir)
        if path.is_file() and _keep_present(name, path, weights_dir, force):
            pass
        elif name in PACKAGED_WEIGHTS:  # no network: the weights ship in an installed package
            convert_packaged_weights(name, weights_dir)
        else:
            spec, source = get_spec(name), weights_source(name)
            if not _hub_reachable():
                raise HubUnreachableError(f"cannot download weights for backbone {name!r} from {source}: the hub "
                                      f"is unreachable (HF_HUB_OFFLINE is set or there is no network); run the "
                                      f"download on a machine with network access and copy {path.name} into "
                                      f"{Path(weights_dir).resolve()}")
            _logger.info("%s: downloading %s", name, source)
            try:
                model = libraries.library_model(spec, "hub", img_size=None)
            except Exception as e:  # hub, HTTP and transport errors of three libraries: one line, never a traceback
                raise _download_error(name, e) from e
            _save_state_dict(model, path)
            write_provenance(path, name, source=source, weights_dir=weights_dir)
            _logger.info("%s: saved %s", name, path)
        paths.append(path)
    return paths


def resolve_weights(name: str, weights: str | os.PathLike | None,
                     weights_dir: str | os.PathLike) -> tuple[Path, str]:
    """The local weight file to load and its sha256, checked (:func:`verify_weights`); the packaged weights are
    converted (again, when the file there fails its check), others downloaded if absent and the hub is
    reachable."""
    if weights is not None:
        path = Path(weights)
        if not path.is_file():
            raise WeightsNotFoundError(f"weight file {path} given for backbone {name!r} does not exist")
        return path, verify_weights(name, path, weights_dir)
    path = weights_path(name, weights_dir)
    if path.is_file() and name in PACKAGED_WEIGHTS:
        try:
            if read_provenance(path) is None:
                raise WeightsMismatchError(f"weight file {path} has no provenance record")
            return path, verify_weights(name, path, weights_dir)
        except WeightsMismatchError as e:
            problem = str(e).split("; make it again")[0]
            _logger.warning("%s: converting it again from package %s", problem, PACKAGED_WEIGHTS[name].distribution)
            try:
                path = convert_packaged_weights(name, weights_dir)
            except WeightsNotFoundError as missing:
                raise WeightsMismatchError(f"{problem}, and it cannot be converted again: {missing}") from None
            return path, verify_weights(name, path, weights_dir)
    if path.is_file():
        return path, verify_weights(name, path, weights_dir)
    if name in PACKAGED_WEIGHTS:
        path = convert_packaged_weights(name, weights_dir)
        return path, verify_weights(name, path, weights_dir)
    if not _hub_reachable():
        raise WeightsNotFoundError(
            f"pretrained weights for backbone {name!r} not found at {path} and the hub is unreachable "
            f"(HF_HUB_OFFLINE is set or there is no network); {_fetch_hint(name, weights_dir)} and copy "
            f"{path.name} into {Path(weights_dir).resolve()}, or pass weights=<file>, or pretrained=false "
            f"for a random initialization")
    path = download_weights([name], weights_dir)[0]
    return path, verify_weights(name, path, weights_dir)

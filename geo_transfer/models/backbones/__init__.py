"""Pretrained feature backbones behind one registry and one factory, laid out as timm lays out its models:

- :mod:`.registry`: the entries (library model, family, tags, the paper's counts) and their lookup; mean, std and
  native input size come from the libraries' own pretrained configs;
- :mod:`.libraries`: the one module of the project that imports timm and open_clip;
- :mod:`.adapters` (with :mod:`.towers`): every library tower behind one :class:`Backbone`, images
  ``(B, 3, S, S)`` to a feature map ``(B, D, h, w)`` and, for ViTs, the CLS token;
- :mod:`.weights` (with :mod:`.weight_files`, :mod:`.packaged`): the local weight file, the hub, the weights that
  ship in a package, provenance records and the record of a run's weights;
- :mod:`.factory`: :func:`create_backbone`;
- ``python -m geo_transfer.models.backbones list|download``: :mod:`.__main__`.

The names below are the package's interface; the rest of the project imports them from here.
"""

from geo_transfer.models.backbones.adapters import Backbone, BackboneOutput
from geo_transfer.models.backbones.factory import SETTINGS, backbone_from_config, create_backbone
from geo_transfer.models.backbones.registry import (
    BACKBONES,
    TAGS,
    BackboneSpec,
    controlled_pairs,
    get_spec,
    input_size,
    spec_value,
    tagged,
)
from geo_transfer.models.backbones.weight_files import (
    HubUnreachableError,
    WeightsDownloadError,
    WeightsMismatchError,
    WeightsNotFoundError,
    sha256_of,
)
from geo_transfer.models.backbones.weights import download_weights, weights_record, weights_source

#: The paper's seven backbones and the six beyond it (docs/backbones.md), in registry order: the tags' sets.
PAPER_BACKBONES = tagged("paper")
BEYOND_PAPER_BACKBONES = tagged("beyond")

__all__ = [
    "BACKBONES", "BEYOND_PAPER_BACKBONES", "PAPER_BACKBONES", "SETTINGS", "TAGS", "Backbone", "BackboneOutput",
    "BackboneSpec", "HubUnreachableError", "WeightsDownloadError", "WeightsMismatchError", "WeightsNotFoundError",
    "backbone_from_config", "controlled_pairs", "create_backbone", "download_weights", "get_spec", "input_size",
    "sha256_of", "spec_value", "tagged", "weights_record", "weights_source",
]

"""geo_transfer: pretrained CNN and ViT backbones transferred to geometric regression."""

from omegaconf import ListConfig, OmegaConf

__version__ = "0.1.0"


def _backbone_norm(name: str, key: str) -> ListConfig:
    """``${backbone_norm:<backbone name>,mean|std}``: the input normalization of a backbone, from the registry
    (:func:`geo_transfer.models.backbones.normalization`), so the data configs never restate it."""
    from geo_transfer.models.backbones import normalization

    norm = normalization(str(name))
    if key not in norm:
        raise ValueError(f"${{backbone_norm:{name},{key}}}: the second argument must be mean or std")
    return ListConfig(norm[key])  # a config node, not a list: OmegaConf.resolve() replaces the node in place


# Registered when any part of the package is imported, so every config composed by train.py, evaluate.py,
# the tests or a notebook resolves ``data.mean`` / ``data.std`` the same way.
if not OmegaConf.has_resolver("backbone_norm"):
    OmegaConf.register_new_resolver("backbone_norm", _backbone_norm)

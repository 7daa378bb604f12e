"""geo_transfer: pretrained CNN and ViT backbones transferred to geometric regression."""

from omegaconf import ListConfig, OmegaConf

__version__ = "0.1.0"


def _backbone_spec(name: str, key: str) -> ListConfig | int:
    """``${backbone_spec:<backbone name>,mean|std|img_size}``: a backbone fact from the registry
    (:func:`geo_transfer.models.backbones.spec_value`), so the configs never restate it."""
    from geo_transfer.models.backbones import spec_value

    value = spec_value(str(name), str(key))
    # A list becomes a config node, not a plain list: OmegaConf.resolve() replaces the node in place.
    return ListConfig(value) if isinstance(value, list) else value


# Registered when any part of the package is imported, so every config composed by train.py, evaluate.py,
# the tests or a notebook resolves ``data.mean`` / ``data.std`` / ``backbone.img_size`` the same way.
if not OmegaConf.has_resolver("backbone_spec"):
    OmegaConf.register_new_resolver("backbone_spec", _backbone_spec)

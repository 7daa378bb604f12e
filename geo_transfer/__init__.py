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


def _backbones(*tags: str) -> str:
    """``${backbones:<tag>[,<tag>...]}``: the registered backbones carrying every tag, comma-separated in registry
    order (:func:`geo_transfer.models.backbones.tagged`), e.g. a grid's axis ``hydra.sweeper.params.backbone:
    ${backbones:paper}``."""
    from geo_transfer.models.backbones import tagged

    return ",".join(tagged(*(str(t) for t in tags)))


# Registered when any part of the package is imported, so every config composed by train.py, evaluate.py,
# the tests or a notebook resolves ``data.mean`` / ``data.std`` / ``backbone.img_size`` the same way.
# ``backbones`` is what a sweep's backbone axis is drawn from.
for _name, _resolver in (("backbone_spec", _backbone_spec), ("backbones", _backbones)):
    if not OmegaConf.has_resolver(_name):
        OmegaConf.register_new_resolver(_name, _resolver)

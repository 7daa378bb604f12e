"""Baselines scored on the same test pairs, with the same metrics, as the model."""

from __future__ import annotations

import torch

from geo_transfer.baselines.eight_point import eight_point_predictor
from geo_transfer.baselines.sift_ransac import MATCHING_BASELINES
from geo_transfer.baselines.simple import constant_predictor, gt_predictor, zero_predictor
from geo_transfer.errors import ConfigError

BASELINES = {
    "rigid": {"zero": zero_predictor},
    # sift_ransac, sift_magsac, orb_ransac on the crops, each also as <name>_full at full resolution
    "fmatrix": {"constant": constant_predictor, "gt": gt_predictor, **MATCHING_BASELINES,
                "eight_point": eight_point_predictor},
}
# What every run reports unless test.baseline_names says otherwise (SIFT+RANSAC is slower: evaluate.py).
DEFAULT_BASELINES = {"rigid": ["zero"], "fmatrix": ["constant", "gt"]}


def baseline_names(cfg) -> list[str]:
    """The baselines every run of ``cfg.task`` reports (config ``test.baseline_names`` overrides)."""
    names = cfg.test.get("baseline_names")
    return list(names) if names is not None else DEFAULT_BASELINES[cfg.task.name]


@torch.no_grad()
def score_baselines(task, dm, names: list[str]) -> dict[str, dict[str, float]]:
    """``{baseline: {metric: value}}`` for each name, over ``dm.test_dataloader()``."""
    known = BASELINES[task.name]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"baseline {unknown[0]!r} is unknown for task={task.name}; choose from {', '.join(known)}")
    predictors = {n: known[n](task, dm) for n in names}
    metrics = {n: task.make_metrics() for n in names}
    for batch in dm.test_dataloader():
        for n, predict in predictors.items():
            task.update_metrics(metrics[n], predict(batch), batch)
    out = {n: {k: float(m.compute()) for k, m in metrics[n].items()} for n in names}
    for n, p in predictors.items():
        if hasattr(p, "failed"):
            out[n]["failed_pairs"] = p.failed
    return out

"""teeter's own paper-size runs (Run P, Run C), whose headline accuracies a report quotes beside
its own: the one made with the report's data's sampler (:func:`paper_size_run`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class ReferenceRun:
    """An earlier teeter run whose headline accuracies a report quotes beside its own."""

    name: str
    description: str
    source: str
    accuracy: dict[str, dict[str, float]]
    """{experiment: {headline key: accuracy}} as :func:`headline` computes them."""
    setup: dict[str, Any]
    """Its settings, keyed as :data:`teeter.experiments.explain.SETUP_FIELDS`, so a report can say in
    which of them a run differs from it."""


_RUN_SETUP = {
    "train_per_group": 500,
    "pitch": 35.0,
    "render_size": 64,
    "size": 64,
    "model": "towernet",
    "pretrained": False,
    "epochs": 30,
    "batch_size": 64,
}
"""What both paper-size runs share (their results files' ``set-up`` and ``commands``)."""

PAPER_SIZE_RUNS: dict[str, ReferenceRun] = {
    "paper": ReferenceRun(
        name="Run P",
        description="teeter's paper-size CPU run of the paper's set-up (Run P): 16 x 1000 scenes, 500 "
        "training scenes per group, the paper sampler at its natural stable rates, pitch-35 camera fit "
        "to each tower, towernet from scratch at 64 px",
        source="docs/results/paper-size-paper-sampler-cpu.json",
        accuracy={
            "intra": {"mean": 0.7728150482601931, "paper_groups": 0.7667427523043426},
            "cross": {"simple_to_complex": 0.61275, "complex_to_simple": 0.4357821089455272},
            "general": {"mean": 0.7832975771903089},
        },
        setup={**_RUN_SETUP, "sampler": "paper", "balanced": False},
    ),
    "calibrated": ReferenceRun(
        name="Run C",
        description="teeter's paper-size CPU run of the calibrated set-up (Run C): 16 x 1000 scenes, 500 "
        "training scenes per group, the calibrated sampler balanced 50/50, pitch-35 camera fit to each "
        "tower, towernet from scratch at 64 px",
        source="docs/results/paper-size-calibrated-cpu.json",
        accuracy={
            "intra": {"mean": 0.713, "paper_groups": 0.7241666666666666},
            "cross": {"simple_to_complex": 0.6075, "complex_to_simple": 0.56425},
            "general": {"mean": 0.825},
        },
        setup={**_RUN_SETUP, "sampler": "calibrated", "balanced": True},
    ),
}
"""teeter's own paper-size runs, one per sampler: a report quotes the one made with its data's sampler."""


def paper_size_run(card: dict[str, Any] | None) -> ReferenceRun:
    """The paper-size run made with the same sampler as the data of ``card``: the paper sampler's
    (today's default) without a card, the calibrated one for a card that predates named samplers."""
    if card is None:
        return PAPER_SIZE_RUNS["paper"]
    return PAPER_SIZE_RUNS.get(
        card.get("parameters", {}).get("sampler") or "calibrated", PAPER_SIZE_RUNS["paper"]
    )


PAPER_TRAIN_PER_GROUP = 500
"""Training scenes per group in the paper and in :data:`PAPER_SIZE_RUNS`."""

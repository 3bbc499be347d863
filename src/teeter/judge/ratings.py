"""How any judge's fall probability becomes an answer on the 1-5 stability scale, and the rater
name that marks such answers as a model's (docs/baselines.md, docs/study.md).

Torch-free and below both the judges (:mod:`teeter.judge.baselines`) and the human study
(:mod:`teeter.study`, which re-exports these names from :mod:`teeter.study.ratings`).
"""

from __future__ import annotations

from collections.abc import Sequence

RATING_CUTS = (0.1, 0.35, 0.65, 0.9)
"""p_fall cut points of the 1-5 scale: p_fall >= 0.9 -> 1, [0.65, 0.9) -> 2, (0.35, 0.65) -> 3,
(0.1, 0.35] -> 4, <= 0.1 -> 5 (symmetric about 0.5)."""
MODEL_PREFIX = "model:"


def rating_from_p_fall(p_fall: float, cuts: Sequence[float] = RATING_CUTS) -> int:
    """The 1-5 answer for a fall probability, by the cut points ``cuts`` (ascending c1 < c2 < c3 < c4):
    p >= c4 -> 1, p >= c3 -> 2, p > c2 -> 3, p > c1 -> 4, else 5."""
    c1, c2, c3, c4 = cuts
    if p_fall >= c4:
        return 1
    if p_fall >= c3:
        return 2
    if p_fall > c2:
        return 3
    if p_fall > c1:
        return 4
    return 5


def model_rater(sigma: float) -> str:
    """The rater name of the IPE observer at noise ``sigma``, marked as a model."""
    return f"{MODEL_PREFIX}ipe(sigma={sigma:g})"

"""The study's 1-5 stability scale: what each answer means, how answers are scored, and how a
model's fall probability becomes an answer (docs/study.md, docs/baselines.md).

People answer 1 "Definitely unstable" ... 5 "Definitely stable". For scoring, 1-2 count as
*unstable* and 4-5 as *stable*, as in the paper; 3 "Cannot tell" by :data:`CANNOT_TELL_CHOICES`.
A model answers by the cut points :data:`RATING_CUTS` on its p_fall (:func:`rating_from_p_fall`)
under a rater name that starts with ``model:`` so it is never taken for a person; those two live
in :mod:`teeter.judge.ratings`, below the judges that answer with them, and are re-exported here.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from teeter.judge.ratings import MODEL_PREFIX as MODEL_PREFIX
from teeter.judge.ratings import RATING_CUTS as RATING_CUTS
from teeter.judge.ratings import model_rater as model_rater
from teeter.judge.ratings import rating_from_p_fall as rating_from_p_fall
from teeter.study.errors import StudyError

RATINGS: tuple[tuple[int, str, str], ...] = (
    (1, "Definitely unstable", "definitely at least one block will move/fall"),
    (2, "Probably unstable", "probably at least one block will move/fall"),
    (3, "Cannot tell", "you are not sure about the stability"),
    (4, "Probably stable", "probably no block will move/fall"),
    (5, "Definitely stable", "definitely no block will move/fall"),
)
"""(value, name, what it means) of each answer, as the participants see them."""
LABELS: dict[int, str] = {n: name for n, name, _ in RATINGS}
CANNOT_TELL_CHOICES = ("half", "wrong", "exclude")
FIRST_BLOCK_RATINGS = (1, 2)
"""The ratings after which a study with the first-block question asks "click the block you think
will fall first": the answers that say a block will move. After a 3 the person has said they cannot
tell and after a 4-5 that nothing moves, so a click there would be a guess the rating contradicts."""


def human_credit(rating: pd.Series, stable: pd.Series, cannot_tell: str = "half") -> pd.Series:
    """Per answer: 1 when the binarized rating (1-2 unstable, 4-5 stable) matches the label, else 0.
    "3 Cannot tell" scores 0.5 (``half``: a coin flip's expected score), 0 (``wrong``) or is left
    out (``exclude``: NaN)."""
    if cannot_tell not in CANNOT_TELL_CHOICES:
        raise StudyError(f"cannot_tell must be one of {', '.join(CANNOT_TELL_CHOICES)}, got {cannot_tell!r}")
    r = rating.astype(int)
    s = stable.astype(bool)
    credit = (((r >= 4) & s) | ((r <= 2) & ~s)).astype(float)
    third = {"half": 0.5, "wrong": 0.0, "exclude": math.nan}[cannot_tell]
    return credit.where(r != 3, third)


CONFIDENCE_BINS = ("[0, 0.2)", "[0.2, 0.4)", "[0.4, 0.6)", "[0.6, 0.8)", "[0.8, 1]")


def model_bin(p_fall: pd.Series) -> pd.Series:
    """A model's P(stable) = 1 - p_fall in 5 equal bins placed on the scale (1 for [0, 0.2) ...
    5 for [0.8, 1]): how the report histograms a model's confidence beside people's answers. It is
    not how a model answers the study; that is :func:`rating_from_p_fall`."""
    q = 1.0 - p_fall.astype(float)
    return (np.minimum(np.floor(q * 5), 4) + 1).astype(int)

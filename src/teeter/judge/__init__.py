"""Judging towers and scoring judges, without torch: the metrics every judge is scored by
(:mod:`~teeter.judge.scoring`), the paper's numbers as data (:mod:`~teeter.judge.paper`), p_fall as a
1-5 rating (:mod:`~teeter.judge.ratings`), the model-based baselines (:mod:`~teeter.judge.baselines`,
their report :mod:`~teeter.judge.baseline_report`), psychometric curves
(:mod:`~teeter.judge.psychometric`) and fall-mask metrics in a report
(:mod:`~teeter.judge.fall_mask_report`)."""

from teeter.base.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {"METHODS": "baselines", "THRESHOLD": "scoring", "wilson": "scoring"},
)

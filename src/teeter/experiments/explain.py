"""Why a run scores what it does: the report's explanation, computed from the run's own numbers
and teeter's reference run of the same sampler, never quoted from a different set-up.

Three readings, each said only where the numbers show it: which headline numbers fall below the
constant predictor; how far the run is from the paper-size run of its sampler and in which
settings the two differ (so a gap is never put down to data size where more than data differs);
and, for the cross-group experiment, the base-rate effect, where a model trained on one side's
fall rate answers the other side with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from teeter.base.report import percent
from teeter.judge import paper

SETUP_FIELDS: dict[str, str] = {
    "train_per_group": "training scenes per group",
    "sampler": "sampler",
    "balanced": "balance",
    "pitch": "camera pitch (degrees)",
    "render_size": "picture size (px)",
    "size": "network input (px)",
    "model": "model",
    "pretrained": "ImageNet weights",
    "epochs": "epochs",
    "batch_size": "batch size",
}
"""The settings compared between a run and its reference run, in the order they are named."""

TIE = 0.005
"""Accuracies closer than this (half a point) read as the same."""


@dataclass(frozen=True)
class Reading:
    """The explanation: ``title`` ("Why lower" where some headline number is below the constant
    predictor or the reference run, else "How it compares") and its sentences."""

    title: str
    sentences: tuple[str, ...]

    @property
    def text(self) -> str:
        return f"{self.title}: " + " ".join(self.sentences)


def setup_of(card: dict[str, Any] | None, **training: Any) -> dict[str, Any]:
    """The comparable set-up of a run: its data's settings from the dataset card (sampler,
    balance, camera pitch, picture size) and ``training`` (any of :data:`SETUP_FIELDS`)."""
    p = (card or {}).get("parameters", {})
    camera = p.get("camera")
    return {
        "sampler": p.get("sampler"),
        "balanced": p.get("balanced"),
        "pitch": camera.get("pitch") if isinstance(camera, dict) else None,
        "render_size": p.get("size"),
        **{k: v for k, v in training.items() if k in SETUP_FIELDS},
    }


def differences(ours: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """'training scenes per group (40 here, 500 there)' for each setting both record and that
    differs, in :data:`SETUP_FIELDS` order."""
    return [
        f"{name} ({_value(ours[k], k)} here, {_value(theirs[k], k)} there)"
        for k, name in SETUP_FIELDS.items()
        if ours.get(k) is not None and theirs.get(k) is not None and ours[k] != theirs[k]
    ]


def unrecorded(ours: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """The settings the reference run records and this run does not, so cannot be compared."""
    return [name for k, name in SETUP_FIELDS.items() if theirs.get(k) is not None and ours.get(k) is None]


def _and(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _value(v: Any, key: str = "") -> str:
    if key == "balanced":
        return "50/50" if v else "natural stable rates"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:g}" if isinstance(v, float) else str(v)


def against_constant(rows: Sequence[dict[str, Any]]) -> str | None:
    """Which headline numbers are below or at the constant predictor, and what that means."""
    below = [r for r in rows if r["agg"].mean < r["agg"].majority - TIE]
    tied = [r for r in rows if abs(r["agg"].mean - r["agg"].majority) <= TIE]
    if not below and not tied:
        return None
    if len(rows) == 1:
        where = "below the constant predictor" if below else "at the constant predictor"
        lead = f"The headline number is {where} ({_pairs(rows)})"
    else:
        parts = []
        if below:
            parts.append(f"{_count(below, rows)} below the constant predictor ({_pairs(below)})")
        if tied:
            parts.append(f"{_count(tied, rows)} at it ({_pairs(tied)})")
        lead = f"Of the {len(rows)} headline numbers, " + " and ".join(parts)
    return (
        lead + ". A model at or below "
        "a judge that only knows each test group's majority answer has not learnt, on this data, "
        "to read a tower beyond its group's base rate."
    )


def _count(some: Sequence[Any], rows: Sequence[Any]) -> str:
    return (
        f"{len(some)} {'is' if len(some) == 1 else 'are'}"
        if len(some) < len(rows)
        else f"all {len(some)} are"
    )


def _pairs(rows: Sequence[dict[str, Any]]) -> str:
    return "; ".join(
        f"{_short(r)} {percent(r['agg'].mean)} against {percent(r['agg'].majority)}" for r in rows
    )


def _short(row: dict[str, Any]) -> str:
    return row["what"].replace(" experiment", "").replace(", mean over", " over")


def against_reference(
    rows: Sequence[dict[str, Any]], ours: dict[str, Any] | None, reference: Any, source: str
) -> str | None:
    """This run beside teeter's paper-size run of the same sampler (``reference``, a
    :class:`teeter.experiments.results.ReferenceRun`), and the settings in which the two differ."""
    compared = [r for r in rows if r["paper_size_run"] is not None]
    if not compared:
        return None
    gaps = "; ".join(
        f"{_short(r)} {percent(r['agg'].mean)} against {percent(r['paper_size_run'])} "
        f"({100 * (r['agg'].mean - r['paper_size_run']):+.1f})"
        for r in compared
    )
    text = f"Beside teeter's paper-size run of this sampler ({source}): {gaps}."
    if ours is None:
        return text + " This run's training settings are not recorded, so the two set-ups cannot be compared."
    diff, missing = differences(ours, reference.setup), unrecorded(ours, reference.setup)
    same = [
        f"{name} ({_value(ours[k], k)})"
        for k, name in SETUP_FIELDS.items()
        if k in reference.setup and ours.get(k) == reference.setup[k]
    ]
    if not diff:
        text += " The two share every compared setting" + (f" ({_and(same)})" if same else "") + "."
    else:
        text += f" The two differ in {_and(diff)}" + (f" and share {_and(same)}" if same else "")
        cost = "these differences cost" if len(diff) > 1 else "this one difference costs"
        text += f"; so, up to chance (the CIs above), the gap is what {cost}."
    if missing:
        text += f" Not recorded for this run: {', '.join(missing)}."
    return text


def base_rate(cross: dict[str, Any], card: dict[str, Any] | None) -> list[str]:
    """For each cross-group setting whose model calls the test towers falling at a rate nearer
    its training groups' fall rate than the test groups' own, one sentence naming the effect."""
    groups = (card or {}).get("groups", {})
    if not groups:
        return []
    out = []
    for key, (train, _) in paper.cross_settings(tuple(groups)).items():
        c = cross.get(key)
        counted = [groups[g] for g in train if "stable" in groups[g] and groups[g].get("scenes")]
        if not c or not c.get("confusion") or not counted:
            continue
        trained = 1 - sum(g["stable"] for g in counted) / sum(g["scenes"] for g in counted)
        tested = 1 - c["stable_rate"]
        m = c["confusion"]
        called = (m["tp"] + m["fp"]) / c["n"]
        if abs(called - trained) < abs(called - tested):
            out.append(
                f"{key.replace('_to_', ' → ').replace('_', ' ').capitalize()}: trained on groups where "
                f"{percent(trained)}% of the towers fall and tested on groups where {percent(tested)}% "
                f"fall, the model calls {percent(called)}% of the test towers falling, nearer its training "
                "side's rate than the test side's, so it scores "
                f"{'below' if c['accuracy'] < c['majority_accuracy'] else 'about'} the constant "
                f"({percent(c['accuracy'])} against {percent(c['majority_accuracy'])}): it carries its "
                "training side's base rate across (the base-rate effect)."
            )
    return out


def reading(
    rows: Sequence[dict[str, Any]],
    results: dict[str, dict[str, Any]],
    card: dict[str, Any] | None,
    reference: Any,
    source: str,
    ours: dict[str, Any] | None,
) -> Reading | None:
    """The explanation under a report's headline table, or None where there is nothing to say."""
    sentences = [
        s
        for s in (
            against_constant(rows),
            against_reference(rows, ours, reference, source),
            *base_rate(results.get("cross", {}).get("cells", {}), card),
        )
        if s
    ]
    if not sentences:
        return None
    lower = any(
        r["agg"].mean < r["agg"].majority - TIE
        or (r["paper_size_run"] is not None and r["agg"].mean < r["paper_size_run"] - TIE)
        for r in rows
    )
    return Reading("Why lower" if lower else "How it compares", tuple(sentences))

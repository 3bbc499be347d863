"""Trained checkpoints that ship inside the package, so a model can be used without training first.

This folder holds ``<name>.pt`` files (each a teeter checkpoint, as a run's best.pt) and
``checkpoints.json``, which lists each one: the model, its input size, what it was trained on (and
the scene groups it learnt, ``groups``), its measured test accuracy beside the constant predictor
of the same test scenes and how both were measured, and the exact commands that retrain it.
``teeter models`` prints the listing; ``teeter predict --model NAME`` and every other ``--model`` take a
shipped name as well as a run folder or a .pt file (:func:`resolve_model`, the one resolver).

``$TEETER_CHECKPOINTS`` (or the ``registry`` parameter) names another folder laid out the same way
(the tests ship checkpoints they train into a temporary one). :func:`ship` adds a run to a registry.
No torch is imported to list the checkpoints.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from teeter.base.errors import TeeterError, TeeterWarning, user_stacklevel
from teeter.base.files import atomic_torch_save, sha256_file
from teeter.base.json_files import write_json

LISTING = "checkpoints.json"
ENV = "TEETER_CHECKPOINTS"


class CheckpointError(TeeterError, ValueError):
    """A model name that is neither a path nor a shipped checkpoint, or a registry that is damaged."""


@dataclass(frozen=True)
class Shipped:
    """One shipped checkpoint, as ``checkpoints.json`` lists it."""

    name: str
    file: str
    """The .pt file, relative to the registry folder."""
    sha256: str
    model: str
    size: int
    """Input size in px; pictures are resized to it as training resized its own."""
    pretrained: bool
    trained_on: str
    """The data it learnt from, in words (groups, scenes, picture size, how it was generated)."""
    accuracy: dict[str, Any]
    """``accuracy``, ``n``, ``ci95`` (Wilson 95%), ``roc_auc``, ``measured`` (on what, how) and
    ``constant``, the constant predictor on the same test scenes (:func:`constant_record`);
    ``photos`` where it was scored on real photographs, with its own ``constant``."""
    commands: tuple[str, ...]
    """The exact commands, in order, that made the data and retrain it from scratch."""
    train_seconds: float | None = None
    """Seconds of training over all its epochs; None where not recorded."""
    notes: str = ""
    record: dict[str, Any] = field(default_factory=dict)
    """The run's resolved training config and the versions that made it."""
    trained_scenes: dict[str, Any] = field(default_factory=dict)
    """The scenes it learnt from or was chosen on: ``seed`` (the data's) and ``digests``
    (:func:`teeter.scene.tower.scene_digest` of every scene of its training half), so a test set
    holding one of them is named (:func:`trained_scenes`)."""
    groups: tuple[str, ...] = ()
    """The scene groups of its training half (``10B-2D-Uni``, ``3C``): what it learnt, so that
    :func:`warn_if_outside` can name a picture of a tower beyond them; empty where not recorded."""
    folder: str = ""
    """The registry folder it was read from (not stored in the listing)."""

    @property
    def path(self) -> Path:
        return Path(self.folder) / self.file

    def listing(self) -> dict[str, Any]:
        """The entry as ``checkpoints.json`` stores it."""
        out = asdict(self)
        out.pop("folder")
        out["commands"] = list(self.commands)
        out["groups"] = list(self.groups)
        return out


def registry_folder(registry: str | Path | None = None) -> Path:
    """The folder of shipped checkpoints: ``registry``, else ``$TEETER_CHECKPOINTS``, else this package's."""
    return Path(registry or os.environ.get(ENV) or Path(__file__).parent)


def shipped(registry: str | Path | None = None) -> dict[str, Shipped]:
    """The shipped checkpoints by name ({} when the registry lists none)."""
    folder = registry_folder(registry)
    listing = folder / LISTING
    if not listing.exists():
        return {}
    try:
        entries = json.loads(listing.read_text())["checkpoints"]
        return {
            e["name"]: Shipped(
                **{
                    **e,
                    "commands": tuple(e["commands"]),
                    "groups": tuple(e.get("groups", ())),
                    "folder": str(folder),
                }
            )
            for e in entries
        }
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{listing} is not a checkpoint listing ({type(e).__name__}: {e})") from None


def resolve_model(spec: str | Path, registry: str | Path | None = None) -> Path:
    """The checkpoint ``spec`` names: a run folder or .pt file where that path exists, else the
    file of the shipped checkpoint of that name; CheckpointError naming the shipped ones otherwise.

    A shipped file whose bytes differ from the listing's sha256 is refused (a damaged install).
    """
    p = Path(spec)
    if p.exists():
        return p
    table = shipped(registry)
    if str(spec) not in table:
        names = ", ".join(table) or "none"
        raise CheckpointError(
            f"no run folder or checkpoint file {str(spec)!r}, and no shipped model of that name; "
            f"shipped models: {names} (teeter models lists them)"
        )
    entry = table[str(spec)]
    if not entry.path.is_file() or sha256_file(entry.path) != entry.sha256:
        raise CheckpointError(
            f"the shipped checkpoint {entry.name} ({entry.path}) is missing or damaged; reinstall teeter"
        )
    return entry.path


def ship(
    run: str | Path,
    name: str,
    *,
    trained_on: str,
    commands: list[str] | tuple[str, ...],
    notes: str = "",
    registry: str | Path | None = None,
    photos: dict[str, Any] | None = None,
) -> Shipped:
    """Add a finished run (its best.pt and eval.json) to a registry as ``name``, replacing an entry
    of that name: the weights are copied to ``<name>.pt`` and the listing records the test accuracy
    the run measured, what it was trained on and ``commands``, the exact commands that retrain it.
    ``photos`` (``accuracy``, ``n``, ``ci95``, ``measured``: a score on real photographs, as
    :func:`teeter.experiments.real.evaluate_photos` measures it) is kept beside the test accuracy, with its
    constant predictor where it holds the ``confusion`` counts. The entry also records the constant
    predictor of the test cells (:func:`constant_record`), the groups it trained on (those of its
    splits.json's scenes, else its config's ``train_groups``) and ``train_seconds``, the sum of
    metrics.csv's epoch seconds, so that a resumed run counts every epoch."""
    import torch

    from teeter import versions

    run = Path(run)
    for needed in ("best.pt", "eval.json", "config.json"):
        if not (run / needed).exists():
            raise CheckpointError(f"{run} has no {needed}; ship a run finished by 'teeter train'")
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        raise CheckpointError(f"a shipped name is letters, digits, - and _, got {name!r}")
    ev = json.loads((run / "eval.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    splits = json.loads((run / "splits.json").read_text()) if (run / "splits.json").exists() else {}
    best = torch.load(run / "best.pt", map_location="cpu", weights_only=True)
    keep = {k: best[k] for k in ("model_state", "model_info", "size", "epoch")}
    folder = registry_folder(registry)
    target = folder / f"{name}.pt"
    atomic_torch_save(keep, target)
    pooled = ev["pooled"]
    groups = ", ".join(ev["groups"])
    if photos and photos.get("confusion"):
        c = photos["confusion"]
        photos = {
            **photos,
            "constant": photo_constant(c["tp"] + c["fn"], sum(c.values()), "from its confusion counts"),
        }
    entry = Shipped(
        name=name,
        file=target.name,
        sha256=sha256_file(target),
        model=ev["model"],
        size=int(ev["size"]),
        pretrained=bool(ev["pretrained"]),
        trained_on=trained_on,
        accuracy={
            "accuracy": pooled["accuracy"],
            "n": pooled["n"],
            "ci95": pooled["ci95"],
            "roc_auc": pooled["roc_auc"],
            "measured": (
                f"the test halves of {groups} ({pooled['n']} scenes never used for training or "
                f"for choosing the checkpoint; best epoch {ev['best_epoch']} by validation accuracy); "
                "Wilson 95% CI"
            ),
            "constant": constant_record(
                ev["groups"],
                f"from the test labels of each group as the run's eval.json counts them ({groups})",
            ),
            **({"photos": photos} if photos else {}),
        },
        commands=tuple(commands),
        train_seconds=_train_seconds(run / "metrics.csv"),
        notes=notes,
        record={"config": cfg["config"], "versions": cfg.get("versions"), "shipped_by": versions("torch")},
        trained_scenes={"seed": cfg.get("data_seed"), "digests": splits.get("digests", [])},
        groups=groups_of(splits.get("fit", []) + splits.get("validation", []))
        or tuple(cfg["config"].get("train_groups") or ()),
        folder=str(folder),
    )
    others = [e.listing() for n, e in shipped(folder).items() if n != name]
    listing = {"checkpoints": sorted([*others, entry.listing()], key=lambda e: e["name"])}
    write_json(folder / LISTING, listing)
    return entry


def _train_seconds(metrics: Path) -> float | None:
    """The sum of a run's epoch seconds (metrics.csv), None where it records none."""
    import csv

    try:
        with metrics.open(newline="") as f:
            seconds = [float(r["seconds"]) for r in csv.DictReader(f) if r.get("seconds")]
    except (OSError, ValueError, KeyError):
        return None
    return round(sum(seconds), 2) if seconds else None


CONSTANT = (
    "a judge that gives each test group's majority answer (stands on a tie; "
    "teeter.experiments.results.constant_predictions), on the same test scenes as the accuracy"
)


def constant_record(cells: dict[str, dict[str, Any]], measured: str) -> dict[str, Any]:
    """The constant predictor of some test cells (:data:`CONSTANT`), from each cell's ``n`` and
    ``majority_accuracy`` (:func:`teeter.judge.scoring.metrics`, as eval.json stores them per group):
    ``accuracy`` pooled over the cells' scenes, ``mean_over_groups``, ``n``, ``groups`` (each
    cell's), and ``measured``: :data:`CONSTANT` and where the labels came from."""
    from teeter.judge.scoring import group_constant_accuracy

    per = {g: c["majority_accuracy"] for g, c in cells.items()}
    return {
        "accuracy": group_constant_accuracy(cells),
        "mean_over_groups": sum(per.values()) / len(per) if per else None,
        "n": sum(int(c["n"]) for c in cells.values()),
        "groups": per,
        "measured": f"{CONSTANT}; {measured}",
    }


def photo_constant(falls: int, n: int, measured: str) -> dict[str, Any]:
    """The constant predictor of a set of photographs: the majority answer ("stands" on a tie),
    right on that share of the ``n`` photos of which ``falls`` fall."""
    stands = falls <= n - falls
    return {
        "accuracy": (n - falls if stands else falls) / n if n else None,
        "n": n,
        "answer": "stands" if stands else "falls",
        "measured": f"a judge that always answers the photos' majority label; {measured}",
    }


def groups_of(scene_ids: list[str]) -> tuple[str, ...]:
    """The groups of some scene ids (``<group>-<6 digits>``), in first-seen order."""
    return tuple(dict.fromkeys(str(sid).rsplit("-", 1)[0] for sid in scene_ids))


def describe_groups(names: tuple[str, ...] | list[str]) -> str:
    """Scene groups in words, by family and block count: "the paper's 16 groups: towers of 4, 6,
    10 or 14 wooden blocks", "2C, 3C, 4C: towers of 2, 3 or 4 painted cubes"; "not recorded" for none."""
    from teeter.scene.tower import GROUP_NAMES, SceneError, parse_group

    if not names:
        return "not recorded"
    try:
        groups = [parse_group(n) for n in names]
    except SceneError:
        return ", ".join(names)
    parts = []
    for family, what in (("paper", "wooden blocks"), ("cubes", "painted cubes")):
        these = [g for g in groups if g.family == family]
        if not these:
            continue
        counts = sorted({g.n_blocks for g in these})
        said = (
            ", ".join(map(str, counts[:-1])) + " or " + str(counts[-1]) if len(counts) > 1 else str(counts[0])
        )
        named = {g.name for g in these} == set(GROUP_NAMES)
        label = "the paper's 16 groups" if named else ", ".join(g.name for g in these)
        parts.append(f"{label}: towers of {said} {what}")
    return "; ".join(parts)


def trained_groups(spec: str | Path, registry: str | Path | None = None) -> tuple[str, ...]:
    """The groups the model ``spec`` (a shipped name, a run folder or a .pt in one) trained on: its
    listing's ``groups``, or the groups of its run's fit and validation scenes (splits.json); empty
    where neither records them (a bare .pt, a run trained from shards)."""
    p = Path(spec)
    if not p.exists():
        entry = shipped(registry).get(str(spec))
        return entry.groups if entry else ()
    run = p if p.is_dir() else p.parent
    try:
        splits = json.loads((run / "splits.json").read_text())
        return groups_of(list(splits.get("fit", [])) + list(splits.get("validation", [])))
    except (OSError, ValueError, AttributeError, TypeError):
        return ()


class OutsideGroupsWarning(TeeterWarning):
    """Pictures of towers outside the groups a model trained on (another block count or family):
    it answers for any picture, but there its p_fall is a guess beyond what it learnt."""


def outside(record: dict[str, Any], groups: tuple[str, ...]) -> bool:
    """Whether a picture's record (:func:`teeter.rendering.renderer.scene_record`) lies outside ``groups``:
    its group is not one of them, or, without a group, no group of theirs has its block count and
    family. False where ``groups`` is empty or unknown (nothing to compare with)."""
    from teeter.scene.tower import SceneError, parse_group

    if not groups:
        return False
    if record.get("group"):
        return record["group"] not in groups
    try:
        known = {(g.n_blocks, g.family) for g in map(parse_group, groups)}
    except SceneError:
        return False
    return (record.get("blocks"), record.get("family", "paper")) not in known


def warn_if_outside(
    spec: str | Path, records: dict[str, dict[str, Any]] | list[tuple[str, dict[str, Any]]]
) -> str | None:
    """Warn once (:class:`OutsideGroupsWarning`) when some pictures (path -> record, as
    :func:`teeter.rendering.pictures.picture_record` reads it, or (path, record) pairs, one per picture
    given, so a picture given twice counts twice) show towers outside the groups the model
    ``spec`` trained on (:func:`outside`); return the message, or None when none do."""
    import warnings

    groups = trained_groups(spec)
    pairs = list(records.items()) if isinstance(records, dict) else list(records)
    hits = [(path, r) for path, r in pairs if outside(r, groups)]
    if not hits:
        return None
    path, r = hits[0]
    what = "painted cubes" if r.get("family") == "cubes" else "wooden blocks"
    group = f", group {r['group']}" if r.get("group") else ""
    message = (
        f"{len(hits)} of the {len(pairs)} teeter pictures given show towers outside what the model "
        f"{str(spec)!r} trained on (the first: {path}, {r['blocks']} {what}{group}); it learnt "
        f"{describe_groups(groups)}, so its p_fall there is a guess beyond its training"
    )
    warnings.warn(message, OutsideGroupsWarning, stacklevel=user_stacklevel())
    return message


def trained_scenes(spec: str | Path, registry: str | Path | None = None) -> set[str]:
    """The digests of the scenes the model ``spec`` names (a shipped name, a run folder or a .pt in
    one) trained on or was chosen on: its listing's ``trained_scenes``, or its run's splits.json;
    empty when neither records them (a bare .pt, a run from before they were recorded)."""
    p = Path(spec)
    if not p.exists():
        entry = shipped(registry).get(str(spec))
        return set(entry.trained_scenes.get("digests", [])) if entry else set()
    run = p if p.is_dir() else p.parent
    try:
        return set(json.loads((run / "splits.json").read_text()).get("digests", []))
    except (OSError, ValueError, AttributeError):
        return set()


class TrainedSceneWarning(TeeterWarning):
    """Test scenes that the model trained on (or was chosen on): its answers there are no test."""


def warn_if_trained(spec: str | Path, digests: dict[str, str], what: str = "test scenes") -> str | None:
    """Warn (:class:`TrainedSceneWarning`, one line) when some of the scenes ``digests`` names
    (scene id -> :func:`teeter.scene.tower.scene_digest`) are scenes the model ``spec`` trained on,
    whose answers are then no test of it; return the message, or None when none are (or nothing
    is recorded)."""
    import warnings

    seen = trained_scenes(spec)
    hits = sorted(sid for sid, d in digests.items() if d in seen)
    if not hits:
        return None
    message = (
        f"{len(hits)} of the {len(digests)} {what} are scenes the model {str(spec)!r} trained on "
        f"(first: {hits[0]}), so its answers on them are no test of it; score it on a dataset made "
        "with another seed (seed 0 is the shipped models')"
    )
    warnings.warn(message, TrainedSceneWarning, stacklevel=user_stacklevel())
    return message


__all__ = [
    "CheckpointError",
    "OutsideGroupsWarning",
    "Shipped",
    "constant_record",
    "describe_groups",
    "outside",
    "photo_constant",
    "trained_groups",
    "warn_if_outside",
    "registry_folder",
    "resolve_model",
    "ship",
    "shipped",
    "TrainedSceneWarning",
    "trained_scenes",
    "warn_if_trained",
]

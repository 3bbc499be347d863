"""Real photographs of towers: a trained model scored on them beside people and other judges.

A photo folder (:mod:`teeter.experiments.photo_folder`: the pictures, labels.csv and, optionally,
people's and other judges' answers) is what a model is scored on. :func:`evaluate_photos` writes
OUT/results.json, OUT/report.md|html, OUT/predictions.csv and the gallery pictures; ``teeter
experiment real`` is that function on the command line.

How every judge is scored (:func:`teeter.judge.scoring.answers_accuracy`): accuracy over every photo in
the folder, a missing answer counted as not correct (so a judge is never flattered by the photos
it skipped), with the accuracy over the answered photos beside it. The average person is the mean
of each person's accuracy, with the range over people and a Wilson interval at that mean over the
photos; the human majority says "falls" where more than half of those who answered said so, and
gives no answer on a tie.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter import __version__
from teeter.base.errors import user_stacklevel
from teeter.base.files import atomic_path, sha256_file, writable_folder
from teeter.base.json_files import MadeBy, json_records, write_results
from teeter.base.report import (
    MISSING,
    Block,
    Figure,
    Heading,
    Paragraph,
    Table,
    code_text,
    percent,
    percent_range,
)
from teeter.experiments.photo_folder import CITATIONS as CITATIONS
from teeter.experiments.photo_folder import HUMANS as HUMANS
from teeter.experiments.photo_folder import IMAGES as IMAGES
from teeter.experiments.photo_folder import LABELS as LABELS
from teeter.experiments.photo_folder import PICTURE_SUFFIXES as PICTURE_SUFFIXES
from teeter.experiments.photo_folder import VLMS as VLMS
from teeter.experiments.photo_folder import PhotoError as PhotoError
from teeter.experiments.photo_folder import Photos as Photos
from teeter.experiments.photo_folder import load_photos as load_photos
from teeter.judge.scoring import (
    THRESHOLD,
    answers_accuracy,
    cohen_kappa,
    correlation,
    judged_to_fall,
    metrics,
    wilson,
)
from teeter.rendering.pictures import PREPROCESSING

# --- scoring ---------------------------------------------------------------------------------


def _warn_if_trained_on(model: str | Path, paths: list[Path]) -> None:
    """A :class:`teeter.learn.checkpoints.TrainedSceneWarning` when the run ``model`` names recorded any
    of these photos (by file stem) among the pictures it fit or was chosen on (a model fine-tuned
    on photos records them as ``photos``); a model trained on renders alone records none."""
    from teeter.learn.checkpoints import TrainedSceneWarning

    if not Path(model).exists():
        return
    run = Path(model) if Path(model).is_dir() else Path(model).parent
    try:
        splits = json.loads((run / "splits.json").read_text())
        seen = set(splits.get("fit", [])) | set(splits.get("validation", [])) | set(splits.get("photos", []))
    except (OSError, ValueError, AttributeError, TypeError):
        return
    hits = sorted(p.stem for p in paths if p.stem in seen)
    if hits:
        warnings.warn(
            f"{len(hits)} of the {len(paths)} photos are pictures the model {str(model)!r} trained on "
            f"(first: {hits[0]}), so its answers on them are no test of it",
            TrainedSceneWarning,
            stacklevel=user_stacklevel(),
        )


def evaluate_photos(
    model: str | Path,
    photos: str | Path,
    out: str | Path,
    *,
    gallery: int = 8,
    device: str = "cpu",
    command: str | None = None,
) -> dict[str, Any]:
    """Score ``model`` on the photo folder ``photos`` and write OUT: results.json (what this returns),
    report.md, report.html, predictions.csv and gallery_wrong.png / gallery_right.png.

    ``model`` is what ``teeter predict --model`` takes: a shipped checkpoint's name (``teeter
    models``), a run folder or a .pt file; the photos go through ``teeter predict``'s own path
    (:func:`~teeter.learn.inference.predict_with_model`, preprocessing :mod:`~teeter.rendering.pictures`).
    ``gallery``
    is the most photos shown in each of the two galleries (wrong, right); ``command`` is recorded.

    Returned (and in results.json): ``n``, ``accuracy``, ``ci95`` (Wilson 95%),
    ``balanced_accuracy``, ``roc_auc``, ``confusion`` (falls positive); ``judges``: for "model",
    "average person", "human majority" and each VLM column, ``accuracy``, ``ci95``, ``n``,
    ``answered``, ``kappa_human_majority`` (the average person adds ``range``, ``sd`` and
    ``people``); ``kappa_human_majority`` and ``human_fraction_correlation`` (p_fall against the
    fraction of people who said "falls": Pearson and Spearman) for the model; ``photos``, one
    record per photo; ``gallery``; and the record of what made it: ``model_record`` (name, path,
    sha256, architecture, input size), ``photo_folder``, ``preprocessing``,
    ``parameters``, ``command``, ``versions``.

    Every input is checked, and every photo read, before anything is written (PhotoError,
    TrainError, CheckpointError or PathError otherwise); each file is written atomically.
    """
    from teeter.learn.training import SizeWarning, predict_with_model

    if gallery < 0:
        raise PhotoError(f"`gallery` is the most photos per gallery, 0 or more; got {gallery}")
    out = writable_folder(out, "out")
    found = load_photos(photos)
    _warn_if_trained_on(model, found.paths())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SizeWarning)
        rows, meta = predict_with_model(model, [str(p) for p in found.paths()], device)
    labels = found.labels
    falls = labels["falls"].to_numpy()
    p_fall = np.array([r["p_fall"] for r in rows], dtype=float)
    judged = judged_to_fall(p_fall).astype(float)
    table = metrics(falls == 0, p_fall)

    fraction = found.humans.mean(axis=1).to_numpy() if found.humans is not None else None
    majority = None
    if fraction is not None:
        majority = np.where(fraction > 0.5, 1.0, np.where(fraction < 0.5, 0.0, np.nan))
    judges = {"model": _judge(falls, judged, majority)}
    if found.humans is not None:
        judges["average person"] = _average_person(falls, found.humans, majority)
        judges["human majority"] = _judge(falls, majority, majority)
    for name in found.vlms.columns if found.vlms is not None else ():
        judges[name] = _judge(falls, found.vlms[name].to_numpy(), majority)

    per_photo = pd.DataFrame(
        {
            "image": labels["image"],
            "falls": falls,
            "p_fall": p_fall,
            "judged_falls": judged.astype(int),
            "correct": (judged == falls).astype(int),
            "human_fraction": fraction if fraction is not None else np.nan,
            "human_majority": majority if majority is not None else np.nan,
        }
    )
    galleries = _galleries(per_photo, gallery)
    asked = {
        "model": str(model),
        "photos": str(found.folder.resolve()),
        "size": meta["size"],
        "gallery": gallery,
    }
    made = MadeBy.now(
        command,
        asked,
        "numpy",
        "pandas",
        "scipy",
        "torch",
        "pillow",
    )
    numbers: dict[str, Any] = {
        "n": table["n"],
        "accuracy": table["accuracy"],
        "ci95": table["ci95"],
        "balanced_accuracy": table["balanced_accuracy"],
        "roc_auc": table["roc_auc"],
        "confusion": table["confusion"],
        "threshold": THRESHOLD,
        "kappa_human_majority": judges["model"]["kappa_human_majority"],
        "human_fraction_correlation": correlation(p_fall, fraction) if fraction is not None else None,
        "judges": judges,
        "photos": json_records(per_photo),
        "gallery": {kind: json_records(frame) for kind, frame in galleries.items()},
        "model_record": _model_record(model, meta),
        "photo_folder": str(found.folder.resolve()),
        "pictures": str(found.pictures.resolve()),
        "unlabelled_pictures": found.unlabelled,
        "preprocessing": {
            "steps": PREPROCESSING,
            "size": meta["size"],
            "own_sizes": _own_sizes(found.paths()),
        },
    }
    result = made.stamp(numbers)
    figures = {
        kind: _gallery_figure(frame, found, out / f"gallery_{kind}.png") for kind, frame in galleries.items()
    }
    for kind, fig in figures.items():
        if fig is None:
            (out / f"gallery_{kind}.png").unlink(missing_ok=True)  # an earlier run's, not this one's
    with atomic_path(out / "predictions.csv") as tmp:
        per_photo.to_csv(tmp, index=False)
    from teeter.base import report

    blocks = _report(result, found, figures, gallery)
    report.write(blocks, out / "report.md", out / "report.html", title=_title(result))
    return write_results(out / "results.json", result, made)


def _judge(falls: np.ndarray, answers: np.ndarray | None, majority: np.ndarray | None) -> dict[str, Any]:
    """A judge's accuracy (missing answers not correct) and its kappa with the human majority
    over the photos where both answered."""
    row = answers_accuracy(falls, answers)
    row["kappa_human_majority"] = None
    if majority is not None:
        both = ~(np.isnan(np.asarray(answers, dtype=float)) | np.isnan(majority))
        row["kappa_human_majority"] = cohen_kappa(np.asarray(answers)[both], majority[both])
    return row


def _average_person(falls: np.ndarray, humans: pd.DataFrame, majority: np.ndarray | None) -> dict[str, Any]:
    """The mean over people of each one's accuracy, the range and spread over people, a Wilson
    interval at the mean over the photos, and the mean of each person's kappa with the majority."""
    people = [_judge(falls, humans[c].to_numpy(), majority) for c in humans.columns]
    acc = np.array([p["accuracy"] for p in people], dtype=float)
    n = len(falls)
    kappas = [p["kappa_human_majority"] for p in people if p["kappa_human_majority"] is not None]
    return {
        "n": n,
        "answered": int(sum(p["answered"] for p in people)),
        "people": len(people),
        "accuracy": float(acc.mean()),
        "ci95": list(wilson(float(acc.mean()) * n, n)),
        "range": [float(acc.min()), float(acc.max())],
        "sd": float(acc.std(ddof=1)) if len(acc) > 1 else 0.0,
        "accuracy_answered": None,
        "kappa_human_majority": float(np.mean(kappas)) if kappas else None,
    }


def _galleries(per_photo: pd.DataFrame, most: int) -> dict[str, pd.DataFrame]:
    """The photos the model gets wrong and right, most confident first (then by name)."""
    confident = (per_photo["p_fall"] - THRESHOLD).abs()
    ranked = per_photo.assign(_c=confident).sort_values(["_c", "image"], ascending=[False, True])
    ranked = ranked.drop(columns="_c")
    return {
        "wrong": ranked[ranked["correct"] == 0].head(most),
        "right": ranked[ranked["correct"] == 1].head(most),
    }


def _model_record(spec: str | Path, meta: dict[str, Any]) -> dict[str, Any]:
    from teeter.learn.checkpoints import shipped

    path = Path(meta["path"])
    entry = shipped().get(str(spec)) if not Path(spec).exists() else None
    return {
        "spec": str(spec),
        "shipped": entry is not None,
        "name": entry.name if entry else path.parent.name if path.name == "best.pt" else path.stem,
        "path": str(path.resolve()),
        "sha256": sha256_file(path),
        "model": meta["model_info"].get("model") if isinstance(meta["model_info"], dict) else None,
        "size": meta["size"],
        "epoch": meta["epoch"],
        "trained_on": entry.trained_on if entry else None,
    }


def _own_sizes(paths: list[Path]) -> dict[str, int]:
    """How many photos had each own size (``"WxH"``), before preprocessing."""
    from PIL import Image

    sizes: dict[str, int] = {}
    for p in paths:
        with Image.open(p) as im:
            key = f"{im.width}x{im.height}"
        sizes[key] = sizes.get(key, 0) + 1
    return dict(sorted(sizes.items(), key=lambda kv: -kv[1]))


THUMBNAIL = 224
"""Gallery pictures are shown at this size, centre-cropped as the model sees them."""


def _gallery_figure(frame: pd.DataFrame, photos: Photos, path: Path) -> Path | None:
    """One row of photos with what the label, the model and people said; None for no photos."""
    if frame.empty:
        return None
    from matplotlib.figure import Figure
    from PIL import Image

    from teeter.rendering.pictures import prepare

    cols = min(len(frame), 4)
    nrow = math.ceil(len(frame) / cols)
    fig = Figure(figsize=(2.4 * cols, 2.8 * nrow))
    axes = fig.subplots(nrow, cols, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (_, r) in zip(axes.ravel(), frame.iterrows()):
        with Image.open(photos.pictures / r["image"]) as im:
            ax.imshow(np.asarray(prepare(im, THUMBNAIL)))
        people = "" if math.isnan(r["human_fraction"]) else f", people {100 * r['human_fraction']:.0f}%"
        truth = "falls" if r["falls"] else "stands"
        ax.set_title(f"{r['image']}: {truth}\np_fall {r['p_fall']:.2f}{people}", fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png", metadata={"Software": f"teeter {__version__}"})
    return path


# --- the report --------------------------------------------------------------------------------


def _title(result: dict[str, Any]) -> str:
    return f"teeter on real photographs: {result['model_record']['name']}"


def _kappa(k: float | None) -> str:
    return MISSING if k is None else f"{k:.2f}"


def _report(
    result: dict[str, Any], photos: Photos, figures: dict[str, Path | None], most: int
) -> list[Block]:
    rec = result["model_record"]
    judges = result["judges"]
    has_humans = "human majority" in judges
    what = (
        f"The model `{rec['name']}` ({rec['model']}, {rec['size']} px"
        + (", shipped with teeter" if rec["shipped"] else "")
        + f") judged {result['n']} photographs in `{result['photo_folder']}`: "
        f"**{percent(result['accuracy'])}%** correct (Wilson 95% CI {percent_range(result['ci95'])}), "
        f"balanced accuracy {percent(result['balanced_accuracy'])}%, ROC-AUC "
        + (MISSING if result["roc_auc"] is None else f"{result['roc_auc']:.3f}")
        + f". {int(sum(photos.labels['falls']))} of the {result['n']} towers fell."
    )
    blocks: list[Block] = [Heading(_title(result)), Paragraph(what)]
    rows = []
    for name, j in judges.items():
        acc = percent(j["accuracy"])
        if name == "average person":
            lo, hi = j["range"]
            acc += f" (per person {percent(lo)}–{percent(hi)}, {j['people']} people)"
        answered = f"{j['answered']}" if name != "average person" else f"{j['answered']} answers"
        rows.append(
            [
                f"**{name}**" if name == "model" else name,
                acc,
                percent_range(j["ci95"]),
                str(j["n"]),
                answered,
                _kappa(j["kappa_human_majority"]),
            ]
        )
    how = "Every judge is scored over every photo: a missing answer counts as not correct."
    if has_humans:
        how += (
            " The average person is the mean of each person's accuracy (with the range over people); "
            "its interval is a Wilson interval at that mean over the photos, so it reads like the "
            "others'. The human majority says *falls* where more than half of the people who answered "
            "said so (a tie is no answer). κ is Cohen's kappa with the human majority on the photos "
            "both answered (for the average person, the mean of each person's)."
        )
    if len(judges) == 1:
        how = f"The folder has no {HUMANS} or {VLMS}, so there are no reference judges to compare with."
    blocks += [
        Heading("Beside people and vision-language models", 2),
        Table(
            ["judge", "accuracy (%)", "Wilson 95% CI", "photos", "answered", "κ with human majority"],
            rows,
            align="lrrrrr",
        ),
        Paragraph(how),
    ]
    corr = result["human_fraction_correlation"]
    if has_humans and corr is not None:
        r = MISSING if corr["pearson_r"] is None else f"{corr['pearson_r']:.2f}"
        rho = MISSING if corr["spearman_rho"] is None else f"{corr['spearman_rho']:.2f}"
        p = MISSING if corr["pearson_p"] is None else f"{corr['pearson_p']:.2g}"
        blocks.append(
            Paragraph(
                f"The model's p_fall against the fraction of people who said *falls*, over {corr['n']} "
                f"photos: Pearson r = {r} (p = {p}), Spearman ρ = {rho} (scipy.stats). Kappa of the "
                f"model with the human majority: {_kappa(result['kappa_human_majority'])}."
            )
        )
    if most:
        blocks += _gallery_blocks(result, figures, most)
    blocks += _record_blocks(result, photos)
    return blocks


def _gallery_blocks(result: dict[str, Any], figures: dict[str, Path | None], most: int) -> list[Block]:
    blocks: list[Block] = [Heading("Gallery", 2)]
    for kind, title in (("wrong", "Photos the model gets wrong"), ("right", "Photos the model gets right")):
        shown = result["gallery"][kind]
        blocks.append(Heading(title, 3))
        if not shown:
            blocks.append(Paragraph("None."))
            continue
        blocks.append(
            Paragraph(
                f"Most confident first, at most {most}; each photo centre-cropped as the model sees it "
                f"(shown at {THUMBNAIL} px, the model sees {result['preprocessing']['size']} px)."
            )
        )
        fig = figures.get(kind)
        if fig is not None:
            blocks.append(Figure(fig.name, title, file=fig))
        blocks.append(
            Table(
                ["photo", "real tower", "p_fall", "people who said falls (%)"],
                [
                    [
                        g["image"],
                        "falls" if g["falls"] else "stands",
                        f"{g['p_fall']:.3f}",
                        percent(g["human_fraction"]),
                    ]
                    for g in shown
                ],
                align="llrr",
            )
        )
    return blocks


def _record_blocks(result: dict[str, Any], photos: Photos) -> list[Block]:
    rec, pre = result["model_record"], result["preprocessing"]
    sizes = ", ".join(f"{n} at {s}" for s, n in pre["own_sizes"].items())
    blocks: list[Block] = [
        Heading("How this was made", 2),
        Paragraph(
            f"Model `{rec['spec']}`: `{rec['path']}` (sha256 `{rec['sha256']}`), {rec['model']} at "
            f"{rec['size']} px, epoch {rec['epoch']}"
            + (f"; trained on {rec['trained_on']}" if rec["trained_on"] else "")
            + f", torch {result['versions'].get('torch')}. "
            + code_text(result["versions"])
        ),
        Paragraph(
            f"Photos: `{result['pictures']}` ({sizes}); labels from `{LABELS}`"
            + (f", people's answers from `{HUMANS}`" if photos.humans is not None else "")
            + (f", models' answers from `{VLMS}`" if photos.vlms is not None else "")
            + (
                f"; {result['unlabelled_pictures']} pictures without a label left out"
                if result["unlabelled_pictures"]
                else ""
            )
            + f". Each photo is {pre['steps']} ({pre['size']} px), exactly as `teeter predict` and "
            "training prepare pictures (`teeter.rendering.pictures.prepare`). A tower is judged to fall when "
            f"p_fall ≥ {result['threshold']}."
        ),
    ]
    if result["command"]:
        blocks.append(Paragraph(f"Command: `{result['command']}`"))
    blocks += [Heading("References", 2), *(Paragraph(c) for c in CITATIONS)]
    return blocks


__all__ = ["CITATIONS", "PhotoError", "Photos", "evaluate_photos", "load_photos"]

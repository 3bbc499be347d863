"""Choices made on real photos, scored out of fold, so the score of a choice is not its own fit.

Anything chosen while looking at the photos (a decision threshold on p_fall, which of several
models) is chosen on k - 1 folds of the photo folder and scored on the fold left out; the
out-of-fold answers of every fold, pooled, give an accuracy that no choice saw
(:func:`cross_validate`, ``teeter experiment real --folds K``). A model fine-tuned on real photos
is scored the same way: fine-tuned on k - 1 folds, scored on the last (:func:`finetune_out_of_fold`).

The folds (:func:`photo_folds`) are stratified by label and seeded, and a photo's fold depends only
on its name, its label, the seed and the other names, not on the order of labels.csv: within each
label the photos are sorted by a hash of the seed and their name and dealt to the folds in turn.
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter.base.files import atomic_path, writable_folder
from teeter.base.json_files import MadeBy, json_records, write_results
from teeter.base.report import Block, Heading, Paragraph, Table, percent, percent_range
from teeter.experiments.photo_folder import CITATIONS, PhotoError, Photos, load_photos
from teeter.experiments.real import evaluate_photos
from teeter.judge.scoring import THRESHOLD, wilson

FOLDS = 5
"""Folds when none are asked for: 80 photos to choose on, 20 to score, of the 100 shared ones."""


def check_folds(k: int, n: int) -> None:
    """PhotoError unless ``k`` folds can be made of ``n`` photos: 2 to ``n``."""
    if isinstance(k, bool) or not isinstance(k, int) or k < 2 or k > n:
        raise PhotoError(
            f"folds must be a whole number from 2 to the number of photos ({n}), got {k!r}: "
            "each fold is scored by a choice made on the others"
        )


def _key(seed: int, name: str) -> str:
    return hashlib.sha256(f"{seed}/{name}".encode()).hexdigest()


def photo_folds(labels: pd.DataFrame, k: int = FOLDS, seed: int = 0) -> np.ndarray:
    """The fold (0 to k - 1) of each photo of ``labels`` (``image``, ``falls``), in its row order.

    Stratified: the photos that fell, then those that stood, each sorted by the hash of the seed
    and the name, are dealt to folds 0, 1, ..., k - 1, 0, ... in one run, so each fold holds
    nearly the same share of each label and the fold sizes differ by at most one."""
    check_folds(k, len(labels))
    fold = np.empty(len(labels), dtype=int)
    dealt = 0
    for label in (1, 0):
        rows = np.flatnonzero(labels["falls"].to_numpy() == label)
        for row in sorted(rows, key=lambda r: _key(seed, str(labels["image"].iloc[r]))):
            fold[row] = dealt % k
            dealt += 1
    return fold


def best_threshold(p_fall: Sequence[float], falls: Sequence[int]) -> float:
    """The threshold t (judged to fall when p_fall >= t) with the most right answers on these
    photos; among ties the one nearest :data:`THRESHOLD`, then the lower. The candidates are
    :data:`THRESHOLD`, the midpoints between neighbouring p_fall values and one beyond each end."""
    p = np.asarray(p_fall, dtype=float)
    y = np.asarray(falls, dtype=int)
    values = np.unique(p)
    cuts = [THRESHOLD, *((values[:-1] + values[1:]) / 2), values[0] - 1e-6, values[-1] + 1e-6]
    scored = sorted(cuts, key=lambda t: (-int(((p >= t) == (y == 1)).sum()), abs(t - THRESHOLD), t))
    return float(scored[0])


def _right(p: np.ndarray, y: np.ndarray, threshold: float) -> np.ndarray:
    return (p >= threshold) == (y == 1)


def _pooled(correct: np.ndarray, per_fold: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(correct)
    return {
        "accuracy": float(correct.mean()),
        "correct": int(correct.sum()),
        "n": n,
        "ci95": list(wilson(float(correct.sum()), n)),
        "mean_over_folds": float(np.mean([f["accuracy"] for f in per_fold])),
        "folds": per_fold,
    }


def out_of_fold_threshold(p_fall: np.ndarray, falls: np.ndarray, fold: np.ndarray) -> dict[str, Any]:
    """The threshold chosen on the other folds (:func:`best_threshold`) applied to each fold:
    pooled ``accuracy`` (``correct`` of ``n``, Wilson ``ci95``), ``mean_over_folds`` and per fold
    ``threshold``, ``accuracy_chosen_on`` (on the other folds), ``n``, ``correct``, ``accuracy``."""
    correct = np.zeros(len(falls), dtype=bool)
    per_fold = []
    for f in range(int(fold.max()) + 1):
        test, fit = fold == f, fold != f
        t = best_threshold(p_fall[fit], falls[fit])
        correct[test] = _right(p_fall[test], falls[test], t)
        per_fold.append(
            {
                "fold": f,
                "threshold": t,
                "accuracy_chosen_on": float(_right(p_fall[fit], falls[fit], t).mean()),
                "n": int(test.sum()),
                "correct": int(correct[test].sum()),
                "accuracy": float(correct[test].mean()),
            }
        )
    return _pooled(correct, per_fold)


def out_of_fold_pick(
    p_fall: dict[str, np.ndarray], falls: np.ndarray, fold: np.ndarray, threshold: float = THRESHOLD
) -> dict[str, Any]:
    """The model (of ``p_fall``: name -> its p_fall per photo) right most often on the other
    folds, at ``threshold``, scored on each fold (ties go to the first named): pooled as
    :func:`out_of_fold_threshold`, per fold ``picked`` and ``accuracy_chosen_on``."""
    names = list(p_fall)
    right = {m: _right(p, falls, threshold) for m, p in p_fall.items()}
    correct = np.zeros(len(falls), dtype=bool)
    per_fold = []
    for f in range(int(fold.max()) + 1):
        test, fit = fold == f, fold != f
        picked = max(names, key=lambda m: (right[m][fit].sum(), -names.index(m)))
        correct[test] = right[picked][test]
        per_fold.append(
            {
                "fold": f,
                "picked": picked,
                "accuracy_chosen_on": float(right[picked][fit].mean()),
                "n": int(test.sum()),
                "correct": int(correct[test].sum()),
                "accuracy": float(correct[test].mean()),
            }
        )
    return _pooled(correct, per_fold)


def _plain(p: np.ndarray, falls: np.ndarray) -> dict[str, Any]:
    correct = _right(p, falls, THRESHOLD)
    return {
        "accuracy": float(correct.mean()),
        "correct": int(correct.sum()),
        "n": len(correct),
        "ci95": list(wilson(float(correct.sum()), len(correct))),
    }


def _labels(models: Sequence[str | Path]) -> list[str]:
    """A short, distinct name per model spec, as its report folder: ``1-photo``, ``2-s3``."""
    out = []
    for i, spec in enumerate(models, 1):
        p = Path(str(spec))
        stem = p.parent.name if p.name in ("best.pt", "last.pt") else p.stem if p.suffix else p.name
        out.append(f"{i}-{stem or 'model'}")
    return out


def _checked(models: Sequence[str | Path], photos: str | Path, folds: int) -> tuple[Photos, list[str]]:
    """The photo folder and the models, every one checked before anything is written."""
    from teeter.learn.checkpoints import resolve_model

    if not models:
        raise PhotoError("give one model or more to score")
    found = load_photos(photos)
    check_folds(folds, len(found.labels))
    for spec in models:
        resolve_model(spec)
    return found, _labels(models)


def cross_validate(
    models: Sequence[str | Path],
    photos: str | Path,
    out: str | Path,
    *,
    folds: int = FOLDS,
    seed: int = 0,
    gallery: int = 8,
    device: str = "cpu",
    command: str | None = None,
) -> dict[str, Any]:
    """Score ``models`` on the photo folder ``photos``, each plainly (its own report, by
    :func:`evaluate_photos`, in OUT/models/<i-name>/) and out of fold over ``folds`` folds
    (:func:`photo_folds` with ``seed``): for each model the threshold chosen on the other folds
    (``threshold``), and, with two or more, the model picked on the other folds (``pick``).

    Writes OUT/results.json (what this returns: ``folds`` (k, seed, sizes), ``models`` (per model:
    ``spec``, ``plain``, ``threshold``), ``pick``), OUT/folds.csv (each photo's label, fold and
    every model's p_fall), report.md and report.html. The folder, the fold count and every model
    are checked before anything is written."""
    if not isinstance(models, (list, tuple)):
        models = [models]
    found, names = _checked(models, photos, folds)
    out = writable_folder(out, "out")
    falls = found.labels["falls"].to_numpy()
    fold = photo_folds(found.labels, folds, seed)
    p_fall: dict[str, np.ndarray] = {}
    per_model: dict[str, Any] = {}
    for spec, name in zip(models, names, strict=True):
        res = evaluate_photos(spec, photos, out / "models" / name, gallery=gallery, device=device)
        p = np.array([r["p_fall"] for r in res["photos"]], dtype=float)
        p_fall[name] = p
        per_model[name] = {
            "spec": str(spec),
            "report": str(Path("models") / name / "report.md"),
            "plain": _plain(p, falls),
            "threshold": out_of_fold_threshold(p, falls, fold),
        }
    table = found.labels.assign(fold=fold, **{f"p_fall {m}": p for m, p in p_fall.items()})
    with atomic_path(out / "folds.csv") as tmp:
        table.to_csv(tmp, index=False)
    numbers: dict[str, Any] = {
        "folds": {"k": folds, "seed": seed, "sizes": np.bincount(fold, minlength=folds).tolist()},
        "n": len(falls),
        "photo_folder": str(found.folder.resolve()),
        "models": per_model,
        "pick": out_of_fold_pick(p_fall, falls, fold) if len(models) > 1 else None,
        "photos": json_records(table),
    }
    asked = {"models": [str(m) for m in models], "photos": str(found.folder.resolve()), "folds": folds}
    made = MadeBy.now(command, {**asked, "seed": seed, "gallery": gallery}, "numpy", "pandas", "torch")
    result = made.stamp(numbers)
    from teeter.base import report

    title = "teeter on real photographs, out of fold"
    report.write(_report(result), out / "report.md", out / "report.html", title=title)
    return write_results(out / "results.json", result, made)


def _row(name: str, what: str, score: dict[str, Any]) -> list[str]:
    return [name, what, f"{percent(score['accuracy'])}", percent_range(score["ci95"]), str(score["n"])]


def _report(result: dict[str, Any]) -> list[Block]:
    k, n = result["folds"]["k"], result["n"]
    rows = []
    for m in result["models"].values():
        rows.append(_row(f"`{m['spec']}`", "plain (threshold 0.5, nothing chosen on photos)", m["plain"]))
        rows.append(_row(f"`{m['spec']}`", "threshold chosen on the other folds", m["threshold"]))
    if result["pick"]:
        rows.append(_row("the model picked on the other folds", "threshold 0.5", result["pick"]))
    blocks: list[Block] = [
        Heading("teeter on real photographs, out of fold"),
        Paragraph(
            f"{n} photos in `{result['photo_folder']}`, dealt into {k} folds stratified by label (seed "
            f"{result['folds']['seed']}; sizes {', '.join(map(str, result['folds']['sizes']))}). A choice "
            "made on photos is made on the other folds and scored on the fold left out; the accuracy "
            "pooled over the folds is one no choice saw."
        ),
        Table(["model", "score", "accuracy (%)", "Wilson 95% CI", "photos"], rows, align="llrrr"),
        Heading("Per fold", 2),
    ]
    fold_rows = []
    for m in result["models"].values():
        for f in m["threshold"]["folds"]:
            fold_rows.append(
                [f"`{m['spec']}`", str(f["fold"]), f"threshold {f['threshold']:.3f}"]
                + [percent(f["accuracy_chosen_on"]), f"{f['correct']} of {f['n']}", percent(f["accuracy"])]
            )
    for f in (result["pick"] or {}).get("folds", []):
        fold_rows.append(
            ["pick", str(f["fold"]), f"model {f['picked']}"]
            + [percent(f["accuracy_chosen_on"]), f"{f['correct']} of {f['n']}", percent(f["accuracy"])]
        )
    blocks += [
        Table(
            ["model", "fold", "chosen", "on the other folds (%)", "right", "on this fold (%)"],
            fold_rows,
            align="lrlrrr",
        ),
        Paragraph(
            "Each model's own report (beside people and VLMs): "
            + ", ".join(f"`{m['report']}`" for m in result["models"].values())
            + "."
        ),
    ]
    if result["command"]:
        blocks.append(Paragraph(f"Command: `{result['command']}`"))
    blocks += [Heading("References", 2), *(Paragraph(c) for c in CITATIONS)]
    return blocks


# --- fine-tuning on photos, out of fold --------------------------------------------------------

FINETUNE_EPOCHS = 15
FINETUNE_LR = 3e-4
FINETUNE_BATCH = 16


def finetune(
    model: str | Path,
    paths: Sequence[Path],
    falls: Sequence[int],
    out: Path,
    *,
    epochs: int = FINETUNE_EPOCHS,
    lr: float = FINETUNE_LR,
    seed: int = 0,
    device: str = "cpu",
) -> list[str]:
    """Fine-tune ``model`` on these photos (every layer, with left-right flips; an ensemble member
    by member, each on its own loss) and write OUT/best.pt (its last epoch) and OUT/splits.json
    naming the photos it fit (``photos``, by file stem, so scoring it on them warns); returns the
    names it read."""
    import torch

    from teeter.base.files import atomic_torch_save
    from teeter.base.json_files import write_json
    from teeter.learn.devices import pick_device, set_cpu_threads
    from teeter.learn.foldercache import read_picture
    from teeter.learn.inference import EnsembleNet, load_model

    set_cpu_threads(None)
    dev = pick_device(device)
    loaded = load_model(model, dev)
    read = [str(Path(p).name) for p in paths]
    x = torch.stack([read_picture(p, loaded.size)[0] for p in paths])
    y = torch.tensor(list(falls), dtype=torch.float32)
    nets = list(loaded.net.members) if isinstance(loaded.net, EnsembleNet) else [loaded.net]
    for i, net in enumerate(nets):
        _fit(net, x, y, epochs=epochs, lr=lr, seed=seed + i, device=dev)
    loaded.net.eval()
    out.mkdir(parents=True, exist_ok=True)
    state = {
        "model_state": loaded.net.state_dict(),
        "model_info": {**loaded.info["model_info"], "finetuned_on_photos": len(read)},
        "size": loaded.size,
        "epoch": epochs,
    }
    atomic_torch_save(state, out / "best.pt")
    write_json(out / "splits.json", {"photos": [Path(r).stem for r in read]})
    return read


def _fit(net: Any, x: Any, y: Any, *, epochs: int, lr: float, seed: int, device: Any) -> None:
    """Train one network on pictures ``x`` (uint8) and labels ``y``, half of each batch mirrored."""
    import torch
    from torch import nn

    from teeter.learn.trainloop import mirror

    torch.manual_seed(seed)
    net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    loss_fn = nn.BCEWithLogitsLoss()
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), FINETUNE_BATCH):
            idx = order[i : i + FINETUNE_BATCH]
            if len(idx) < 2:
                continue
            xb = mirror(x[idx], torch.rand(len(idx), generator=gen) < 0.5).to(device)
            opt.zero_grad()
            loss_fn(net(xb), y[idx].to(device)).backward()
            opt.step()
    net.eval()


def finetune_out_of_fold(
    model: str | Path,
    photos: str | Path,
    out: str | Path,
    *,
    folds: int = FOLDS,
    seed: int = 0,
    epochs: int = FINETUNE_EPOCHS,
    lr: float = FINETUNE_LR,
    device: str = "cpu",
    command: str | None = None,
) -> dict[str, Any]:
    """``model`` fine-tuned on the photos of all folds but one (:func:`finetune`, into
    OUT/fold-F) and scored on that one, for every fold: OUT/results.json (what this returns)
    with the pooled out-of-fold ``accuracy`` (``correct``, ``n``, ``ci95``, ``mean_over_folds``),
    ``folds`` (per fold: ``fit``, the photo names that fine-tune read, ``test``, its own photos,
    ``correct``, ``accuracy``) and ``plain``, the model before fine-tuning on the same photos."""
    from teeter.learn.inference import SizeWarning, predict_with_model

    found, _ = _checked([model], photos, folds)
    out = writable_folder(out, "out")
    falls = found.labels["falls"].to_numpy()
    fold = photo_folds(found.labels, folds, seed)
    paths = found.paths()
    names = found.labels["image"].tolist()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SizeWarning)  # photos are of their own size, as evaluate_photos says
        rows, _ = predict_with_model(model, [str(p) for p in paths], device)
    before = np.array([r["p_fall"] for r in rows], dtype=float)
    p_after = np.zeros(len(falls))
    per_fold = []
    for f in range(folds):
        fit = np.flatnonzero(fold != f)
        test = np.flatnonzero(fold == f)
        run = out / f"fold-{f}"
        read = finetune(
            model, [paths[i] for i in fit], falls[fit], run, epochs=epochs, lr=lr, seed=seed, device=device
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SizeWarning)
            scored, _ = predict_with_model(run, [str(paths[i]) for i in test], device)
        p_after[test] = [r["p_fall"] for r in scored]
        right = _right(p_after[test], falls[test], THRESHOLD)
        per_fold.append(
            {
                "fold": f,
                "fit": read,
                "test": [names[i] for i in test],
                "n": len(test),
                "correct": int(right.sum()),
                "accuracy": float(right.mean()),
            }
        )
    correct = _right(p_after, falls, THRESHOLD)
    numbers = {
        **_pooled(correct, per_fold),
        "plain": _plain(before, falls),
        "k": folds,
        "photo_folder": str(found.folder.resolve()),
        "photos": json_records(found.labels.assign(fold=fold, p_fall_before=before, p_fall=p_after)),
    }
    asked = {"model": str(model), "photos": str(found.folder.resolve()), "folds": folds, "seed": seed}
    made = MadeBy.now(command, {**asked, "epochs": epochs, "lr": lr}, "numpy", "torch")
    return write_results(out / "results.json", numbers, made)


__all__ = [
    "FOLDS",
    "best_threshold",
    "check_folds",
    "cross_validate",
    "finetune",
    "finetune_out_of_fold",
    "out_of_fold_pick",
    "out_of_fold_threshold",
    "photo_folds",
]

"""``teeter reproduce``: the data generated, the three experiments and the pilot run, and the
report written (:func:`reproduce`); or the photo model retrained and scored on real photos
(:func:`reproduce_photo`). OUT holds OUT/data (the generated dataset), OUT/report.md,
OUT/report.html and OUT/results.json; a rerun resumes.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from teeter import versions
from teeter.base.json_files import MadeBy, write_results
from teeter.base.report import Figure
from teeter.data.dataset import GenerateConfig, load_card
from teeter.experiments import explain
from teeter.experiments.config import ExperimentConfig
from teeter.experiments.presets import SHARED_PHOTOS, PhotoPreset, Preset, preset
from teeter.experiments.report import made_text, overview, write_report
from teeter.experiments.runs import Progress, check_settings, experiments_summary, plan_runs, run_setup
from teeter.experiments.setups import EXPERIMENTS, SETUPS
from teeter.scene.tower import GROUP_NAMES


def reproduce_photo(
    out: str | Path,
    photos: str | Path = SHARED_PHOTOS,
    *,
    preset: PhotoPreset = PhotoPreset(),
    device: str = "auto",
    workers: int | None = None,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Generate the cube data, train ``photo`` from scratch and score it once on ``photos``:
    OUT/data-cubes-96px, OUT/photo (the run), and in OUT the photo report of
    :func:`teeter.experiments.real.evaluate_photos` (results.json, report.md, report.html, predictions.csv,
    galleries) with the run's record added to results.json (``preset``, ``rendered_test``,
    ``runs``, ``overview``). The photo folder is checked before anything is made; a rerun resumes."""
    from teeter.base.files import writable_folder
    from teeter.data.dataset import generate
    from teeter.experiments.photo_folder import load_photos
    from teeter.experiments.real import evaluate_photos
    from teeter.learn.training import check_config, train_and_evaluate

    load_photos(photos)
    out = writable_folder(out)
    data = out / f"data-cubes-{preset.render_size}px"
    cfg = preset.train_config(data, out / "photo", device)
    check_config(cfg)
    earlier = _earlier_runs(out)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    t0 = time.time()
    say = _stages(progress, 3)
    say(
        f"data: the cube family, {preset.per_group} towers per group, into {data} (reused where already made)"
    )
    generate(data, preset.generate_config(), workers=workers, progress=progress, allow_reserved_seed=True)
    t_data = time.time() - t0
    say(f"training: {cfg.model} from scratch, {cfg.epochs} epochs, into {out / 'photo'}")
    ev = train_and_evaluate(cfg, resume=(out / "photo" / "config.json").exists(), progress=progress)
    command = command or f"teeter reproduce --preset photo --out {out} --photos {photos}"
    say(f"scoring: the photos in {photos}, report in {out}")
    res = evaluate_photos(out / "photo", photos, out, command=command)
    runs = [
        *earlier,
        {
            "started": started,
            "seconds": round(time.time() - t0, 1),
            "data_seconds": round(t_data, 1),
            "machine": _machine(),
            "command": command,
            "versions": versions("torch", "numpy"),
        },
    ]
    pooled = ev["pooled"]
    lines = [
        f"photo preset: {preset.notes}; {pooled['n']} rendered test towers: "
        f"{100 * pooled['accuracy']:.1f}% (best epoch {ev.get('best_epoch')}, validation "
        f"{100 * ev['best_val_accuracy']:.1f}%)",
        f"on the {res['n']} photos of {photos}: {100 * res['accuracy']:.1f}% "
        f"(Wilson 95% CI {100 * res['ci95'][0]:.1f}-{100 * res['ci95'][1]:.1f}); "
        + ", ".join(
            f"{name} {100 * j['accuracy']:.1f}%" for name, j in res["judges"].items() if name != "model"
        ),
    ]
    res.update(
        rendered_test={k: pooled[k] for k in ("accuracy", "n", "ci95", "roc_auc")},
        best_val_accuracy=ev["best_val_accuracy"],
        runs=runs,
        overview=lines,
    )
    scored = MadeBy.of(res)
    made = MadeBy(command, {**scored.parameters, "preset": asdict(preset)}, scored.versions)
    return write_results(out / "results.json", res, made)


def _machine() -> str:
    import torch

    dev = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return f"{platform.machine()}, {os.cpu_count()} cores, {dev}, load average {load} at the end"


def reproduce(
    out: str | Path,
    preset_name: str | Preset = "quick",
    *,
    device: str = "auto",
    workers: int | None = None,
    pretrained: bool | str = False,
    sampler: str | None = None,
    balanced: bool | None = None,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Generate the data, run the three experiments and the pilot, write report.md/.html and
    results.json (the :func:`teeter.experiments.results.summary` cells, model, preset, ``data``, ``runs`` and
    ``overview``). ``sampler`` and ``balanced``, when given, replace the preset's.

    Rerunning the same command resumes: the dataset ledger and every finished run are reused, and
    the call's timing is added to ``runs`` after the earlier calls' (the first is the real run).
    ``overview`` holds the report's opening as a few lines for a terminal. Every run's settings
    (device, pretrained weights, model, size) are checked before the data is generated.
    """
    import torch

    from teeter.base.files import writable_folder
    from teeter.data.dataset import generate

    if preset_name == "photo":
        return reproduce_photo(out, device=device, workers=workers, progress=progress, command=command)
    out = writable_folder(out)
    gpu = torch.cuda.is_available() and device in ("auto", "cuda")
    ps = preset_name if isinstance(preset_name, Preset) else preset(preset_name, gpu)
    chosen = {"sampler": sampler, "balanced": balanced}
    ps = replace(ps, **{k: v for k, v in chosen.items() if v is not None})
    data = out / f"data-{ps.render_size}px"
    ec = ExperimentConfig(
        data=str(data),
        out=str(out),
        pretrained=pretrained,
        device=device,
        progress=progress,
        **ps.experiment_settings(),
    )
    check_settings(ec)
    earlier = _earlier_runs(out)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    t0 = time.time()
    gen = GenerateConfig(
        per_group=ps.per_group,
        size=ps.render_size,
        nudges=0,
        sampler=ps.sampler,
        balanced=ps.balanced,
    )
    gen = replace(gen, groups=ps.groups) if ps.groups else gen
    say = _stages(progress, 3)
    say(
        f"data: {gen.per_group} towers in each of {len(gen.groups or GROUP_NAMES)} groups, the "
        f"{gen.sampler} sampler, {gen.size} px, into {data} (reused where already made)"
    )
    generate(data, gen, workers=workers, progress=progress)
    t_data = time.time() - t0
    plan = plan_runs(ec, EXPERIMENTS)
    say(
        f"experiments: {sum(len(specs) for _, specs in plan)} trainings of {ps.model} from "
        + ("ImageNet weights" if pretrained else "scratch")
        + " ("
        + ", ".join(f"{setup.name} {len(specs)}" for setup, specs in plan)
        + "; finished ones are reused)"
    )
    bar = Progress(ec, plan)
    try:
        done = {n: run_setup(SETUPS[n], ec, bar) for n in EXPERIMENTS}
    finally:
        bar.close()
    card = load_card(data)
    if command is None:
        command = f"teeter reproduce --preset {ps.name} --out {out} --sampler {ps.sampler}"
        command += {None: "", True: " --balance", False: " --natural"}[ps.balanced]
    runs = [
        *earlier,
        {
            "started": started,
            "seconds": round(time.time() - t0, 1),
            "data_seconds": round(t_data, 1),
            "experiment_seconds": round(time.time() - t0 - t_data, 1),
            "machine": _machine(),
            "command": command,
            "versions": versions("torch", "numpy"),
        },
    ]
    what = (
        f"`{command}`: the {ps.name} preset{f' ({ps.notes})' if ps.notes else ''}; {ps.model} "
        f"{'ImageNet-pretrained' if pretrained else 'trained from scratch'} at {ps.size} px, "
        f"{ps.epochs} epochs ({ps.intra_epochs} per intra-group run), batch {ps.batch_size}."
    )
    trains = sorted(g["train"] for g in card["groups"].values())
    setup = explain.setup_of(
        card,
        train_per_group=trains[len(trains) // 2],
        size=ps.size,
        model=ps.model,
        pretrained=bool(pretrained),
        epochs=ps.epochs,
        batch_size=ps.batch_size,
    )
    opening, lines = overview(
        done,
        what=what,
        card=card,
        train_per_group=setup["train_per_group"],
        made=made_text(runs),
        setup=setup,
        base=out,
    )
    say(f"report: {out / 'report.md'}, report.html and results.json")
    opening.append(example_figure(data, out))
    write_report(out, "To Fall Or Not To Fall: reproduction report", opening, done)
    numbers = {
        **experiments_summary(done, ec),
        "data": {k: card["parameters"].get(k) for k in ("sampler", "balanced", "size", "camera", "seed")},
        "runs": runs,
        "overview": lines,
    }
    made = MadeBy(runs[-1]["command"], {"preset": asdict(ps)}, runs[0]["versions"])
    return write_results(out / "results.json", numbers, made)


def _stages(progress: bool, total: int) -> Callable[[str], None]:
    """A function that prints '[i/total] text' on stdout as each stage starts (when ``progress``),
    so a terminal says what runs before the bars of that stage appear."""
    count = iter(range(1, total + 1))

    def say(text: str) -> None:
        if progress:
            print(f"[{next(count)}/{total}] {text}", flush=True)

    return say


def example_figure(data: Path, out: Path) -> Figure:
    """OUT/examples.png (:func:`teeter.data.views.examples`) as the report shows it."""
    from teeter.data.views import examples

    path = examples(data, out / "examples.png")
    size = load_card(data).get("parameters", {}).get("size", "?")
    return Figure(
        path.name,
        f"What the network sees: for each group, the first test tower that stands and the first that "
        f"falls (Bullet's answer), at the data's {size} px. The answer hangs on where each block's "
        "weight sits over the block below it, often a pixel or less at this size.",
        path,
    )


def _earlier_runs(out: Path) -> list[dict[str, Any]]:
    """The timing records of earlier calls that made ``out`` (its results.json's ``runs``)."""
    try:
        return list(json.loads((out / "results.json").read_text()).get("runs", []))
    except (OSError, ValueError, AttributeError):
        return []

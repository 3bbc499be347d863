"""Pictures for people: one scene beside its outcome, and a contact sheet per group."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from teeter.base.errors import TeeterError
from teeter.base.files import atomic_path
from teeter.data.dataset import get_sim, load_card, load_index
from teeter.physics.simulation import SimResult, final_scene, simulate
from teeter.rendering.renderer import fall_mask, render
from teeter.scene.camera import Camera
from teeter.scene.tower import Scene


def show_scene(
    scene: Scene,
    out: str | Path,
    *,
    sim: SimResult | None = None,
    size: int = 320,
    title: str = "",
    camera: Camera = Camera(),
) -> Path:
    """Write a figure of ``scene`` with its label and, when it falls, its fall mask (the blocks
    that move) and its state at t = T.

    ``sim`` is simulated here when not given."""
    sim = sim or simulate(scene)
    final = None if sim.stable else final_scene(scene, sim)
    return _outcome_figure(scene, final, sim.moved, out, size=size, title=title, camera=camera)


def show_dataset_scene(data: str | Path, scene_id: str, out: str | Path, size: int = 320) -> Path:
    """``show_scene`` for a stored scene, from its stored physics record (no re-simulation), seen
    through the dataset's own camera."""
    from teeter.data.rerender import LEGACY_CAMERA

    camera = Camera(**load_card(data)["parameters"].get("camera", LEGACY_CAMERA))
    rec = get_sim(data, scene_id)
    scene = rec["scene"]
    final = None
    if not rec["stable"]:
        final = scene.moved_to(rec["final_positions"], rec["final_orientations"])
    return _outcome_figure(scene, final, rec["moved"], out, size=size, title=scene_id, camera=camera)


FALL_RGB = (214, 40, 40)
"""The colour of the fall mask's pixels in ``teeter show``; the rest of the picture is greyed."""


def outcome_panels(
    scene: Scene, final: Scene | None, moved: Sequence[int], *, size: int, camera: Camera
) -> list[tuple[str, np.ndarray]]:
    """The pictures ``teeter show`` puts side by side (title, H x W x 3 uint8): the tower at t = 0
    and, when it falls, its fall mask (the picture greyed, the pixels of the blocks in ``moved``
    in :data:`FALL_RGB`: :func:`teeter.rendering.renderer.fall_mask` of the same rendering) and its state
    at t = 2 s, all through one camera."""
    start = render(scene, size, camera=camera)
    panels = [("t = 0", start.rgb)]
    if final is not None:
        grey = start.rgb.mean(axis=2, keepdims=True) * 0.5 + 100
        falls = fall_mask(start.mask + 1, moved)[..., None] > 0
        tinted = np.where(falls, np.array(FALL_RGB, dtype=float), grey.repeat(3, axis=2))
        blocks = f"{len(moved)} block{'' if len(moved) == 1 else 's'}"
        panels.append((f"fall mask: {blocks}", tinted.astype(np.uint8)))
        panels.append(("t = 2 s", render(final, size, frame=scene, camera=camera).rgb))
    return panels


def _outcome_figure(
    scene: Scene,
    final: Scene | None,
    moved: Sequence[int],
    out: str | Path,
    *,
    size: int,
    title: str,
    camera: Camera,
) -> Path:
    from matplotlib.figure import Figure

    n_moved = len(moved)
    panels = outcome_panels(scene, final, moved, size=size, camera=camera)
    fig = Figure(figsize=(3.2 * len(panels), 3.6))
    axes = fig.subplots(1, len(panels), squeeze=False)
    for ax, (name, img) in zip(axes[0], panels):
        ax.imshow(img)
        ax.set_title(name, fontsize=10)
        ax.axis("off")
    verdict = "STABLE" if final is None else f"UNSTABLE: {n_moved} of {len(scene.blocks)} blocks moved"
    colour = "#1a7f37" if final is None else "#b42318"
    fig.suptitle(f"{title}  {verdict}".strip(), fontsize=11, color=colour)
    fig.tight_layout()
    return _save(fig, Path(out))


class ViewError(TeeterError, ValueError):
    """A picture of the dataset that cannot be shown (missing, or not a picture)."""


def _picture(path: Path, size: int | None) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as opened:
            img = opened.convert("RGB")
    except FileNotFoundError:
        raise ViewError(f"{path} is missing; check the dataset with: teeter verify DATA") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise ViewError(
            f"{path} does not decode as a picture ({type(e).__name__}); "
            "check the dataset with: teeter verify DATA"
        ) from None
    return np.asarray(img.resize((size, size)) if size else img)


def contact_sheets(
    data: str | Path, out_dir: str | Path, *, per_group: int = 8, size: int | None = None
) -> list[Path]:
    """One PNG per group: its first ``per_group`` scenes (stable and unstable mixed), labelled.

    Every picture is read before any sheet is written, so a broken one (ViewError naming it)
    leaves nothing behind; each sheet is written atomically."""
    from matplotlib.figure import Figure

    df = load_index(data)
    out_dir = Path(out_dir)
    groups = []
    for group, rows in df.groupby("group", sort=False):
        rows = rows.sort_values("candidate").head(per_group)
        groups.append((group, rows, [_picture(Path(data) / r["image"], size) for _, r in rows.iterrows()]))
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for group, rows, pictures in groups:
        cols = min(len(rows), 8)
        nrow = int(np.ceil(len(rows) / cols))
        fig = Figure(figsize=(1.8 * cols, 2.0 * nrow))
        axes = fig.subplots(nrow, cols, squeeze=False)
        for ax in axes.ravel():
            ax.axis("off")
        for ax, (_, r), img in zip(axes.ravel(), rows.iterrows(), pictures):
            ax.imshow(img)
            ok = bool(r["stable"])
            ax.set_title("stable" if ok else "falls", fontsize=8, color="#1a7f37" if ok else "#b42318")
        fig.suptitle(str(group), fontsize=11)
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"{group}.png"))
    return paths


def examples(data: str | Path, out: str | Path, *, split: str = "test") -> Path:
    """One picture of a tower that stands and one of a tower that falls (by Bullet) from each
    group's ``split`` half, at the dataset's own picture size: what a model of that data sees.
    Written atomically to ``out``; ViewError names a picture that is missing or broken."""
    from matplotlib.figure import Figure

    index = load_index(data)
    df = index[index["split"] == split].sort_values("candidate", kind="stable")
    tiles = []
    for group in dict.fromkeys(index["group"]):
        rows = df[df["group"] == group]
        for stable in (True, False):
            first = rows[rows["stable"] == stable].head(1)
            for _, r in first.iterrows():
                tiles.append(
                    (
                        f"{group}\n{'stands' if stable else 'falls'}",
                        stable,
                        _picture(Path(data) / r["image"], None),
                    )
                )
    cols = min(len(tiles), 8) or 1
    nrow = max(1, int(np.ceil(len(tiles) / cols)))
    fig = Figure(figsize=(1.6 * cols, 1.9 * nrow))
    axes = fig.subplots(nrow, cols, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (title, stable, img) in zip(axes.ravel(), tiles):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=7, color="#1a7f37" if stable else "#b42318")
    fig.tight_layout()
    return _save(fig, Path(out))


def _save(fig: Any, path: Path) -> Path:
    """Write a matplotlib figure to ``path`` as PNG, whole or not at all.

    The figures here are ``matplotlib.figure.Figure`` objects made without pyplot, so drawing them
    neither switches the caller's backend (a notebook's inline one) nor needs closing."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    return path

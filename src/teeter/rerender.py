"""Re-render a whole dataset at another size or camera from its stored geometry, simulating nothing.

``rerender(DIR, DIR2, size=800)`` writes a complete dataset folder DIR2: the same index (the same
scenes, labels, splits and image paths; only the pictures' digests are the new pictures'), a
picture per scene made by the same :func:`teeter.rendering.render` call that
:func:`teeter.dataset.generate` makes, and a card that records the re-render and its source.
A rerun with the same arguments resumes (pictures already there are kept); DIR2 never replaces a
dataset made otherwise.

``randomize`` draws every scene's look again under another domain-randomization setting
(:mod:`teeter.randomize`) from the same per-candidate picture streams, so the same towers and
labels are seen under other pictures: how the randomization ablation of docs/real.md is made.
The ``size`` factor stays the source's whatever is asked, since it shaped the towers Bullet
labelled. The scenes in the new index carry their new looks (and camera), so ``teeter scene``
and ``teeter render`` of one give its new picture.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

from . import __version__
from .camera import Camera
from .dataset import DatasetError, is_url, load_card, read_file, sha256
from .files import atomic_path, atomic_write, checksum
from .randomize import Randomize, draw, from_record
from .rendering import RenderError, render
from .scenes import look_rng, parse_group, scene_from_dict

LEGACY_CAMERA = {"pitch": 12.0, "yaw": 0.0, "fov": 30.0, "framing": "auto"}
"""The camera of datasets made before the camera was a parameter (teeter 0.1)."""


def _job(job: tuple[str, int, Camera, bool]) -> tuple[bytes, bytes | None]:
    scene_json, size, camera, mask = job
    pic = render(scene_from_dict(json.loads(scene_json), check=False), size, camera=camera)
    return pic.png(), (pic.mask_png() if mask else None)


def relook(scene_json: str, camera: Camera, randomize: Randomize | None) -> str:
    """A stored scene with its look seen through ``camera`` and, with ``randomize``, drawn again
    from its candidate's picture stream (its scale, the geometry, kept); a scene without a look
    is left as it is unless ``randomize`` is given."""
    data = json.loads(scene_json)
    meta = data.get("meta", {})
    look = meta.get("look")
    if look is None and randomize is None:
        return scene_json
    look = dict(look or {"style": "wood"})
    if randomize is not None:
        group = parse_group(meta["group"])
        fresh = draw(randomize, look_rng(int(meta["seed"]), group, int(meta["index"])))
        look = {"style": look["style"], **fresh, "scale": look.get("scale", 1.0)}
    look = {
        "style": look["style"],
        "camera": asdict(camera),
        **{k: v for k, v in look.items() if k not in ("style", "camera")},
    }
    return json.dumps({**data, "meta": {**meta, "look": look}})


def rerender(
    source: str | Path,
    out: str | Path,
    *,
    size: int | None = None,
    camera: Camera | None = None,
    workers: int | None = None,
    progress: bool = True,
    command: str | None = None,
    randomize: Randomize | None = None,
) -> Path:
    """Write the dataset ``source`` re-rendered at ``size`` px through ``camera`` (each defaults to
    the source's), its looks drawn again under ``randomize`` when given, into the folder ``out``;
    return the path of its index."""
    import io
    from dataclasses import replace

    import pyarrow.parquet as pq
    from tqdm.auto import tqdm

    card = load_card(source)
    params = card["parameters"]
    size = params["size"] if size is None else size
    if not 16 <= size <= 2048:
        raise RenderError(f"`size` must be 16 to 2048 px (got {size})")
    camera = camera or Camera(**params.get("camera", LEGACY_CAMERA))
    out = Path(out)
    if is_url(out):
        raise DatasetError("a re-rendered dataset goes to a local folder; copy it up afterwards")
    if not is_url(source) and out.resolve() == Path(source).resolve():
        raise DatasetError(f"`out` {out} is the source dataset; choose a new folder")
    from .verify import require_verified

    require_verified(source)
    index_bytes = read_file(source, "index.parquet")
    if out.exists() and not out.is_dir():
        raise DatasetError(f"`out` {out} is a file; a re-render goes to a new folder")
    if randomize is not None:
        randomize = replace(randomize, size=from_record(params.get("randomize")).size)
    claim = {"source": str(source), "size": size, "camera": asdict(camera)}
    if randomize is not None:
        claim["randomize"] = asdict(randomize)
    claim_path = out / "work" / "rerender.json"
    if claim_path.exists():
        if json.loads(claim_path.read_text()) != claim:
            raise DatasetError(
                f"{out} holds another re-render; rerun with the same arguments or choose another `out`"
            )
    elif out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out} is not empty; a re-render goes to a new folder")
    else:
        atomic_write(claim_path, (json.dumps(claim, indent=2) + "\n").encode())
    table = pq.read_table(io.BytesIO(index_bytes), columns=["image", "mask", "scene"]).to_pydict()
    table["scene"] = [relook(sc, camera, randomize) for sc in table["scene"]]
    todo = [
        (image, mask, scene)
        for image, mask, scene in zip(table["image"], table["mask"], table["scene"], strict=True)
        if not (out / image).exists() or (mask is not None and not (out / mask).exists())
    ]
    started = time.time()
    jobs = ((scene, size, camera, mask is not None) for _, mask, scene in todo)
    workers = workers or os.cpu_count() or 1
    pool = ProcessPoolExecutor(workers) if workers > 1 else None
    try:
        made = pool.map(_job, jobs, chunksize=8) if pool else map(_job, jobs)
        bar = tqdm(total=len(table["image"]), initial=len(table["image"]) - len(todo), disable=not progress)
        for (image, mask, _), (png, mask_png) in zip(todo, made, strict=True):
            atomic_write(out / image, png)
            if mask is not None:
                atomic_write(out / mask, mask_png)  # type: ignore[arg-type]
            bar.update(1)
        bar.close()
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    new_card: dict[str, Any] = {
        **card,
        "name": out.name,
        "made_by": f"teeter {__version__}",
        "command": command or f"teeter render {source} --out {out} --size {size}",
        "parameters": {
            **params,
            "size": size,
            "camera": asdict(camera),
            **({"randomize": asdict(randomize)} if randomize is not None else {}),
        },
        "rerendered_from": {
            "source": str(source),
            "command": card.get("command"),
            "size": params["size"],
            "camera": params.get("camera", LEGACY_CAMERA),
            "randomize": params.get("randomize"),
        },
        "seconds_last_run": round(time.time() - started, 1),
    }
    index = _with_digests(_with_scenes(pq.read_table(io.BytesIO(index_bytes)), table["scene"]), out)
    with atomic_path(out / "index.parquet") as tmp:
        with pq.ParquetWriter(tmp, index.schema) as writer:
            for part in _group_runs(index):
                writer.write_table(part)
        new_card["checksums"] = {"index.parquet": checksum(tmp)}
    atomic_write(out / "dataset.json", (json.dumps(new_card, indent=2) + "\n").encode())
    return out / "index.parquet"


def _with_scenes(index: Any, scenes: list[str]) -> Any:
    """The index with its ``scene`` column (and ``look``, the scene's look) replaced by ``scenes``."""
    import pyarrow as pa

    found = [json.loads(sc).get("meta", {}).get("look") for sc in scenes]
    looks = [None if look is None else json.dumps(look) for look in found]
    if "look" not in index.column_names:
        if all(look is None for look in looks):
            return index
        index = index.add_column(
            index.schema.get_field_index("scene"), "look", pa.array(looks, pa.large_string())
        )
    for name, values in (("scene", scenes), ("look", looks)):
        field = index.schema.field(name)
        index = index.set_column(index.schema.get_field_index(name), field, pa.array(values, field.type))
    return index


def _with_digests(index: Any, out: Path) -> Any:
    """The index with each picture's SHA-256 and size replaced by those of the picture in ``out``."""
    import pyarrow as pa

    for kind in ("image", "mask"):
        if f"{kind}_sha256" not in index.column_names:
            continue
        data = [None if rel is None else (out / rel).read_bytes() for rel in index.column(kind).to_pylist()]
        for name, values in (
            (f"{kind}_sha256", [None if d is None else sha256(d) for d in data]),
            (f"{kind}_bytes", [None if d is None else len(d) for d in data]),
        ):
            field = index.schema.field(name)
            index = index.set_column(index.schema.get_field_index(name), field, pa.array(values, field.type))
    return index


def _group_runs(index: Any) -> list[Any]:
    """The index cut into one table per scene group (one row group each, as generate writes it)."""
    groups = index.column("group").to_pylist()
    starts = [k for k in range(len(groups)) if k == 0 or groups[k] != groups[k - 1]]
    return [index.slice(a, b - a) for a, b in zip(starts, [*starts[1:], len(groups)])]

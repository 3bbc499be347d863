"""Re-render a whole dataset at another size or camera from its stored geometry, simulating nothing.

``rerender(DIR, DIR2, size=800)`` writes a complete dataset folder DIR2: the same index (the same
scenes, labels, splits and image paths; only the pictures' digests are the new pictures'), a
picture per scene made by the same :func:`teeter.rendering.render` call that
:func:`teeter.dataset.generate` makes, and a card that records the re-render and its source.
A rerun with the same arguments resumes (pictures already there are kept); DIR2 never replaces a
dataset made otherwise.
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
from .rendering import RenderError, render
from .scenes import scene_from_dict

LEGACY_CAMERA = {"pitch": 12.0, "yaw": 0.0, "fov": 30.0, "framing": "auto"}
"""The camera of datasets made before the camera was a parameter (teeter 0.1)."""


def _job(job: tuple[str, int, Camera, bool]) -> tuple[bytes, bytes | None]:
    scene_json, size, camera, mask = job
    pic = render(scene_from_dict(json.loads(scene_json), check=False), size, camera=camera)
    return pic.png(), (pic.mask_png() if mask else None)


def rerender(
    source: str | Path,
    out: str | Path,
    *,
    size: int | None = None,
    camera: Camera | None = None,
    workers: int | None = None,
    progress: bool = True,
    command: str | None = None,
    mask: bool = False,
) -> Path:
    """Write the dataset ``source`` re-rendered at ``size`` px through ``camera`` (each defaults to
    the source's) into the folder ``out``; return the path of its index. ``mask=True`` also draws a
    block-id mask (``masks/<group>/<scene_id>.png``) for every scene the source has none for."""
    import io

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
    claim = {
        "source": str(source),
        "size": size,
        "camera": asdict(camera),
        **({"mask": True} if mask else {}),
    }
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
    source_index = pq.read_table(io.BytesIO(index_bytes))
    if mask:
        source_index = _with_mask_paths(source_index)
    table = source_index.select(["image", "mask", "scene"]).to_pydict()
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
            "mask": bool(params.get("mask")) or mask,
        },
        "rerendered_from": {
            "source": str(source),
            "command": card.get("command"),
            "size": params["size"],
            "camera": params.get("camera", LEGACY_CAMERA),
        },
        "seconds_last_run": round(time.time() - started, 1),
    }
    index = _with_digests(source_index, out)
    with atomic_path(out / "index.parquet") as tmp:
        with pq.ParquetWriter(tmp, index.schema) as writer:
            for part in _group_runs(index):
                writer.write_table(part)
        new_card["checksums"] = {"index.parquet": checksum(tmp)}
    atomic_write(out / "dataset.json", (json.dumps(new_card, indent=2) + "\n").encode())
    return out / "index.parquet"


def _with_mask_paths(index: Any) -> Any:
    """The index with a mask path (``masks/<group>/<scene_id>.png``, as generate names them) where
    a scene has none, and the mask columns typed to hold them."""
    import pyarrow as pa

    paths = [
        m if m is not None else f"masks/{g}/{s}.png"
        for m, g, s in zip(
            index.column("mask").to_pylist(),
            index.column("group").to_pylist(),
            index.column("scene_id").to_pylist(),
            strict=True,
        )
    ]
    for name, kind, values in (
        ("mask", pa.large_string(), paths),
        ("mask_sha256", pa.large_string(), index.column("mask_sha256").to_pylist()),
        ("mask_bytes", pa.int64(), index.column("mask_bytes").to_pylist()),
    ):
        k = index.schema.get_field_index(name)
        index = index.set_column(k, pa.field(name, kind), pa.array(values, kind))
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

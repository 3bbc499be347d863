"""Re-render a whole dataset at another size or camera from its stored geometry, simulating nothing.

``rerender(DIR, DIR2, size=800)`` writes a complete dataset folder DIR2: the same index (the same
scenes, labels, splits and image paths; only the pictures' digests are the new pictures'), a
picture per scene made by the same :func:`teeter.rendering.renderer.render` call that
:func:`teeter.data.dataset.generate` makes, and a card that records the re-render and its source.
With ``masks=True`` (or when the source has block masks) each scene also gets its block-id mask
and its fall mask (the pixels of the blocks in the stored ``moved`` list), the same bytes that
``generate --mask`` writes, so a dataset made without masks gains them without simulating.
A rerun with the same arguments resumes (pictures already there are kept); DIR2 never replaces a
dataset made otherwise.

``randomize`` draws every scene's look again under another domain-randomization setting
(:mod:`teeter.scene.randomize`) from the same per-candidate picture streams, so the same towers and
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

from teeter import __version__
from teeter.base.files import atomic_path, atomic_write, checksum
from teeter.base.identity import differing
from teeter.base.json_files import write_json
from teeter.base.storage import is_url
from teeter.data.datafolder import PICTURES, DatasetError, load_card, picture_path, read_file, sha256
from teeter.data.genconfig import OPTIONAL, GenerateConfig
from teeter.rendering.renderer import RenderError, render
from teeter.scene.camera import Camera
from teeter.scene.randomize import Randomize, draw, from_record
from teeter.scene.tower import look_rng, parse_group, scene_from_dict

LEGACY_CAMERA = {"pitch": 12.0, "yaw": 0.0, "fov": 30.0, "framing": "auto"}
"""The camera of datasets made before the camera was a parameter (teeter 0.1)."""


def _job(job: tuple[str, int, Camera, list[int] | None]) -> tuple[bytes, bytes | None, bytes | None]:
    scene_json, size, camera, moved = job
    pic = render(scene_from_dict(json.loads(scene_json), check=False), size, camera=camera)
    if moved is None:
        return pic.png(), None, None
    return pic.png(), pic.mask_png(), pic.fall_mask_png(moved)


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
    masks: bool = False,
    randomize: Randomize | None = None,
    workers: int | None = None,
    progress: bool = True,
    command: str | None = None,
) -> Path:
    """Write the dataset ``source`` re-rendered at ``size`` px through ``camera`` (each defaults to
    the source's) into the folder ``out``, its looks drawn again under ``randomize`` when given,
    with block and fall masks when ``masks`` or the source has block masks; return the path of its
    index."""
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
    from teeter.data.verify import require_verified

    require_verified(source)
    index_bytes = read_file(source, "index.parquet")
    if out.exists() and not out.is_dir():
        raise DatasetError(f"`out` {out} is a file; a re-render goes to a new folder")
    masks = bool(masks or params.get("mask"))
    claim = {"source": str(source), "size": size, "camera": asdict(camera), "masks": masks}
    if randomize is not None:
        randomize = replace(randomize, size=from_record(params.get("randomize")).size)
        claim["randomize"] = asdict(randomize)
    claim_path = out / "work" / "rerender.json"
    if claim_path.exists():
        if differing(json.loads(claim_path.read_text()), claim):
            raise DatasetError(
                f"{out} holds another re-render; rerun with the same arguments or choose another `out`"
            )
    elif out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out} is not empty; a re-render goes to a new folder")
    else:
        write_json(claim_path, claim)
    index = pq.read_table(io.BytesIO(index_bytes), pre_buffer=False)
    paths = _paths(index, masks)
    scenes = [relook(sc, camera, randomize) for sc in index.column("scene").to_pylist()]
    moved = index.column("moved").to_pylist()
    todo = [k for k, row in enumerate(paths) if any(not (out / rel).exists() for rel in row.values() if rel)]
    started = time.time()
    jobs = ((scenes[k], size, camera, list(moved[k]) if masks else None) for k in todo)
    workers = workers or os.cpu_count() or 1
    pool = ProcessPoolExecutor(workers) if workers > 1 else None
    try:
        made = pool.map(_job, jobs, chunksize=8) if pool else map(_job, jobs)
        bar = tqdm(total=len(paths), initial=len(paths) - len(todo), disable=not progress)
        for k, pictures in zip(todo, made, strict=True):
            for kind, data in zip(PICTURES, pictures, strict=True):
                if data is not None:
                    atomic_write(out / paths[k][kind], data)  # type: ignore[operator]
            bar.update(1)
        bar.close()
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    new_card: dict[str, Any] = {
        **card,
        "name": out.name,
        "made_by": f"teeter {__version__}",
        "command": command
        or f"teeter render {source} --out {out} --size {size}" + (" --mask" if masks else ""),
        "parameters": {
            **{k: v for k, v in params.items() if k not in OPTIONAL},  # no depth maps or views
            "size": size,
            "camera": asdict(camera),
            "mask": masks,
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
    index = _with_digests(_with_paths(_with_labels(_with_scenes(index, scenes)), paths), out)
    with atomic_path(out / "index.parquet") as tmp:
        with pq.ParquetWriter(tmp, index.schema) as writer:
            for part in _group_runs(index):
                writer.write_table(part)
        new_card["checksums"] = {"index.parquet": checksum(tmp)}
    write_json(out / "dataset.json", new_card)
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


def _paths(index: Any, masks: bool) -> list[dict[str, str | None]]:
    """Each scene's picture paths in the re-render: the source's image path, and with ``masks``
    the block and fall mask paths where ``generate --mask`` puts them."""
    images, ids, groups = (index.column(c).to_pylist() for c in ("image", "scene_id", "group"))
    return [
        {
            "image": image,
            **{kind: picture_path(kind, group, sid) if masks else None for kind in ("mask", "fall_mask")},
        }
        for image, sid, group in zip(images, ids, groups, strict=True)
    ]


def _with_paths(index: Any, paths: list[dict[str, str | None]]) -> Any:
    """The index with its mask and fall mask columns (paths, digests, sizes) typed and placed as
    :func:`teeter.data.dataset.generate` writes them: after the image's, null-typed without masks. An
    index made before fall masks existed gains their columns."""
    import pyarrow as pa

    masks = bool(paths) and paths[0]["mask"] is not None
    text, whole = pa.large_string(), pa.int64()
    previous = "image_bytes"
    for kind in ("mask", "fall_mask"):
        values = [row[kind] for row in paths]
        for name, kind_type in ((kind, text), (f"{kind}_sha256", text), (f"{kind}_bytes", whole)):
            field = pa.field(name, kind_type if masks else pa.null())
            column = pa.array(values if name == kind else [None] * len(values), field.type)
            if name in index.column_names:
                index = index.set_column(index.schema.get_field_index(name), field, column)
            else:
                index = index.add_column(index.schema.get_field_index(previous) + 1, field, column)
            previous = name
    return index


def _with_labels(index: Any) -> Any:
    """The index with the per-scene labels that teeter added after it was made (the analytic
    margin, ``near_edge``, the critical block and sub-stack, the first blocks to move) computed
    from the stored geometry and ``first_exceeded``, placed where :func:`teeter.data.dataset.generate`
    puts them; an index that has them is returned as it is."""
    import pyarrow as pa

    from teeter.data.index import index_schema, statics_columns
    from teeter.physics.simulation import first_moved

    schema = index_schema(GenerateConfig(mask=True))
    statics = ("margin", "near_edge", "critical_block", "critical_stack")
    values: dict[str, list[Any]] = {}
    if any(name not in index.column_names for name in statics):
        scenes = index.column("scene").to_pylist()
        rows = [statics_columns(scene_from_dict(json.loads(s), check=False)) for s in scenes]
        values = {name: [r[name] for r in rows] for name in statics}
    if "first_moved" not in index.column_names:
        values["first_moved"] = [first_moved(f) for f in index.column("first_exceeded").to_pylist()]
    for name in [n for n in schema.names if n in values and n not in index.column_names]:
        before = schema.names[: schema.names.index(name)]
        at = max((index.schema.get_field_index(n) for n in before if n in index.column_names), default=-1) + 1
        index = index.add_column(at, schema.field(name), pa.array(values[name], schema.field(name).type))
    return index


def _with_digests(index: Any, out: Path) -> Any:
    """The index with each picture's SHA-256 and size replaced by those of the picture in ``out``."""
    import pyarrow as pa

    for kind in PICTURES:
        if index.schema.field(kind).type == pa.null():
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

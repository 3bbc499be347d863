"""The index and the card a dataset's ledgers become: one row per scene (the scene, its label,
its pictures' paths and digests, the analytic statics columns), written one group at a time, and
dataset.json with every parameter, version, count and checksum (docs/dataset.md#the-index)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from teeter import __version__, versions
from teeter.base.files import atomic_path, checksum
from teeter.base.json_files import write_json
from teeter.data.datafolder import PICTURES, DatasetError, sha256
from teeter.data.depthviews import view_rows, write_views
from teeter.data.genconfig import GenerateConfig, command_for, split_scenes
from teeter.data.ledger import read_ledger
from teeter.physics.simulation import ENGINES, engine_record, first_moved
from teeter.scene.tower import Scene, parse_group, scene_from_dict

NEAR_EDGE_MM = 5.0
"""A scene is ``near_edge`` when its analytic margin is within this many mm of zero (docs/dataset.md)."""


def _with_digests(row: dict[str, Any], read: Callable[[str], bytes]) -> dict[str, Any]:
    """A ledger row with the digests and sizes of its pictures (the ledgers of older datasets
    lack them: the pictures are read and hashed)."""
    row = dict(row)
    for kind in PICTURES:
        if row.get(kind) is not None and f"{kind}_sha256" not in row:
            try:
                data = read(row[kind])
            except FileNotFoundError:
                raise DatasetError(
                    f"{row[kind]} is missing; rerun the same command to make it again"
                ) from None
            row[f"{kind}_sha256"], row[f"{kind}_bytes"] = sha256(data), len(data)
    return row


def _index_rows(
    group: str, rows: list[dict[str, Any]], config: GenerateConfig, read: Callable[[str], bytes]
) -> list[dict[str, Any]]:
    taken = [_with_digests(r, read) for r in [r for r in rows if r["accepted"]][: config.per_group]]
    split = split_scenes(taken, config.seed, group, config.split)
    g = parse_group(group)
    out = []
    for r in taken:
        sim = r["sim"]
        scene = scene_from_dict(r["scene"], check=False)
        lo, hi = scene.bounds()
        statics = statics_columns(scene)
        out.append(
            {
                "scene_id": r["scene_id"],
                "group": group,
                "n_blocks": g.n_blocks,
                "depth": g.depth,
                "sizes": g.sizes,
                "sampler": config.sampler,
                "split": split[r["scene_id"]],
                "stable": bool(r["stable"]),
                "image": r["image"],
                "mask": r["mask"],
                "image_sha256": r["image_sha256"],
                "image_bytes": r["image_bytes"],
                "mask_sha256": r.get("mask_sha256"),
                "mask_bytes": r.get("mask_bytes"),
                "fall_mask": r.get("fall_mask"),
                "fall_mask_sha256": r.get("fall_mask_sha256"),
                "fall_mask_bytes": r.get("fall_mask_bytes"),
                "candidate": r["index"],
                "height": float(hi[2]),
                "n_moved": sim["n_moved"],
                "max_displacement": sim["max_displacement"],
                "fragile": sim["fragile"],
                **statics,
                "moved": sim["moved"],
                "displacement": sim["displacement"],
                "rotation": sim["rotation"],
                "first_exceeded": sim["first_exceeded"],
                "first_moved": first_moved(sim["first_exceeded"]),
                "final_positions": json.dumps(sim["final_positions"]),
                "final_orientations": json.dumps(sim["final_orientations"]),
                "look": json.dumps(r["scene"]["meta"]["look"])
                if "look" in r["scene"].get("meta", {})
                else None,
                "scene": json.dumps(r["scene"]),
            }
        )
    return out


def statics_columns(scene: Scene) -> dict[str, Any]:
    """The index columns that rigid-body statics gives ``scene``
    (:func:`~teeter.physics.statics.analytic_judge`):
    ``margin`` in mm, signed (positive: every sub-stack's centre of mass is inside its support;
    None for a block in the air, margin minus infinity), ``near_edge``, and where the tower first
    fails, ``critical_block`` and its load ``critical_stack``."""
    from teeter.physics.statics import analytic_judge

    a = analytic_judge(scene)
    margin = 1000 * a.margin if np.isfinite(a.margin) else None
    return {
        "margin": margin,
        "near_edge": margin is not None and abs(margin) < NEAR_EDGE_MM,
        "critical_block": a.critical_block,
        "critical_stack": a.critical_stack,
    }


def index_schema(config: GenerateConfig) -> Any:
    """The Arrow schema of index.parquet (column order as :func:`_index_rows` builds the rows)."""
    import pyarrow as pa

    text, whole, real, flag = pa.large_string(), pa.int64(), pa.float64(), pa.bool_()
    return pa.schema(
        [
            ("scene_id", text),
            ("group", text),
            ("n_blocks", whole),
            ("depth", text),
            ("sizes", text),
            ("sampler", text),
            ("split", text),
            ("stable", flag),
            ("image", text),
            ("mask", text if config.mask else pa.null()),
            ("image_sha256", text),
            ("image_bytes", whole),
            ("mask_sha256", text if config.mask else pa.null()),
            ("mask_bytes", whole if config.mask else pa.null()),
            ("fall_mask", text if config.mask else pa.null()),
            ("fall_mask_sha256", text if config.mask else pa.null()),
            ("fall_mask_bytes", whole if config.mask else pa.null()),
            ("candidate", whole),
            ("height", real),
            ("n_moved", whole),
            ("max_displacement", real),
            ("fragile", flag if config.nudges else pa.null()),
            ("margin", real),
            ("near_edge", flag),
            ("critical_block", whole),
            ("critical_stack", pa.list_(whole)),
            ("moved", pa.list_(whole)),
            ("displacement", pa.list_(real)),
            ("rotation", pa.list_(real)),
            ("first_exceeded", pa.list_(real)),
            ("first_moved", pa.list_(whole)),
            ("final_positions", text),
            ("final_orientations", text),
            ("look", text),
            ("scene", text),
        ]
    )


def write_index(
    out: Path,
    config: GenerateConfig,
    *,
    command: str | None = None,
    seconds: float = 0.0,
    name: str | None = None,
    read: Callable[[str], bytes] | None = None,
) -> Path:
    """Write index.parquet and dataset.json from the ledgers (atomically, last).

    The index is written one group at a time (a row group each), so the client holds one
    group's rows, not the whole dataset's. It holds the SHA-256 and size of every picture, and
    the card the SHA-256 and size of the index, so :mod:`teeter.data.verify` can name what changed.
    ``read`` fetches a picture by its path relative to the dataset (default: from ``out``).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    read = read or (lambda rel: (out / rel).read_bytes())
    schema = index_schema(config)
    groups_card: dict[str, dict[str, Any]] = {}
    view_parts = []
    with atomic_path(out / "index.parquet") as tmp:
        with pq.ParquetWriter(tmp, schema) as writer:
            for group in config.groups:
                rows = read_ledger(out / "work" / f"{group}.jsonl")
                index_rows = _index_rows(group, rows, config, read)
                if len(index_rows) < config.per_group:
                    made = f"only {len(index_rows)} of {config.per_group} scenes are made"
                    raise DatasetError(f"{group}: {made}")
                assert list(index_rows[0]) == schema.names
                writer.write_table(pa.Table.from_pylist(index_rows, schema=schema))
                if config.depth or config.views is not None:
                    taken = [r for r in rows if r["accepted"]][: config.per_group]
                    view_parts.append(view_rows(taken, group))
                last = max(r["candidate"] for r in index_rows)
                considered = [r for r in rows if r["index"] <= last]
                frag = [r["fragile"] for r in index_rows if r["fragile"] is not None]
                groups_card[group] = {
                    "scenes": len(index_rows),
                    "stable": sum(r["stable"] for r in index_rows),
                    "train": sum(r["split"] == "train" for r in index_rows),
                    "test": sum(r["split"] == "test" for r in index_rows),
                    "candidates": len(considered),
                    "acceptance_rate": round(len(index_rows) / len(considered), 4),
                    "natural_stable_rate": round(sum(r["stable"] for r in considered) / len(considered), 4),
                    "fragile_rate": round(sum(frag) / len(frag), 4) if frag else None,
                    "seconds_per_candidate": round(float(np.mean([r["seconds"] for r in considered])), 4),
                }
        index_sum = checksum(tmp)
    sums = {"index.parquet": index_sum}
    if view_parts:
        sums["views.parquet"] = write_views(out, view_parts)
    counts = {k: sum(g[k] for g in groups_card.values()) for k in ("scenes", "stable", "train", "test")}
    card = {
        "name": name or out.name,
        "made_by": f"teeter {__version__}",
        "command": command or command_for(config, out),
        "parameters": json.loads(json.dumps({"groups": config.groups, **config.identity()})),
        "versions": versions(*ENGINES[config.engine].distributions, "numpy", "pandas", "pyarrow"),
        "engine": engine_record(config.engine),
        "counts": counts,
        "base_rate_stable": round(counts["stable"] / counts["scenes"], 4),
        "groups": groups_card,
        "checksums": sums,
        "seconds_last_run": round(seconds, 1),
    }
    write_json(out / "dataset.json", card)
    return out / "index.parquet"

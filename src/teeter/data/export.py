"""A dataset folder exported for others' tools: Hugging Face ``datasets`` and Croissant.

``export_hf(DATA, OUT)`` writes OUT with ``data/<split>-00000-of-00001.parquet`` per split (every
index column, its Arrow type kept, the pictures embedded as ``Image`` features: a struct of the
PNG ``bytes`` and its ``path`` in the dataset folder), ``README.md`` (the dataset card with the
YAML block the Hub and ``datasets.load_dataset(OUT)`` read: licence, task, size, splits, features)
and ``croissant.json`` (Croissant 1.0 JSON-LD of the same files). Neither ``datasets`` nor
``mlcroissant`` is needed to write them; the ``hf`` extra installs both to read and check them.

Everything is written into a temporary folder beside OUT and renamed onto it at the end, so a run
that fails leaves nothing behind; OUT must be missing or empty.
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path
from typing import Any

from teeter import __version__
from teeter.base.storage import is_url
from teeter.data.datafolder import PICTURES, DatasetError, load_card, read_file, sha256
from teeter.data.depthviews import with_views
from teeter.data.verify import VerifyError, require_verified

FORMATS = ("hf",)
"""The export formats ``teeter export --format`` knows."""

SPLITS = ("train", "test")
HOMEPAGE = "https://arxiv.org/abs/1604.00066"
CROISSANT_CONTEXT = {
    "@language": "en",
    "@vocab": "https://schema.org/",
    "citeAs": "cr:citeAs",
    "column": "cr:column",
    "conformsTo": "dct:conformsTo",
    "cr": "http://mlcommons.org/croissant/",
    "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"},
    "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "samplingRate": "cr:samplingRate",
    "equivalentProperty": "cr:equivalentProperty",
    "dct": "http://purl.org/dc/terms/",
    "examples": {"@id": "cr:examples", "@type": "@json"},
    "extract": "cr:extract",
    "field": "cr:field",
    "fileProperty": "cr:fileProperty",
    "fileObject": "cr:fileObject",
    "fileSet": "cr:fileSet",
    "format": "cr:format",
    "includes": "cr:includes",
    "isLiveDataset": "cr:isLiveDataset",
    "jsonPath": "cr:jsonPath",
    "key": "cr:key",
    "md5": "cr:md5",
    "parentField": "cr:parentField",
    "path": "cr:path",
    "recordSet": "cr:recordSet",
    "references": "cr:references",
    "regex": "cr:regex",
    "repeated": "cr:repeated",
    "replace": "cr:replace",
    "sc": "https://schema.org/",
    "separator": "cr:separator",
    "source": "cr:source",
    "subField": "cr:subField",
    "transform": "cr:transform",
}
CITATION = (
    "Li, W., Azimi, S., Leonardis, A., Fritz, M. (2016). To Fall Or Not To Fall: A Visual Approach to "
    "Physical Stability Prediction. arXiv:1604.00066."
)


def export_hf(
    data: str | Path, out: str | Path, *, license: str = "cc-by-4.0", name: str | None = None
) -> Path:
    """Export dataset folder (or URL) ``data`` to the folder ``out`` for ``datasets.load_dataset`` and
    Croissant, and return ``out``. The dataset is verified first (index digest, picture sizes and
    digests) and every picture embedded must match its SHA-256 in the index; DatasetError for an
    ``out`` that holds files or lies inside ``data``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"`out` {out} is not an empty folder; give a new one")
    require_verified(data)
    _not_inside(data, out)
    card = load_card(data)
    table = pq.read_table(io.BytesIO(read_file(data, "index.parquet")))
    schema = table.schema
    pictures = [k for k in PICTURES if k in schema.names and not pa.types.is_null(schema.field(k).type)]
    table, views = with_views(data, table)
    pictures += views
    tmp = out.with_name(f".{out.name}.export.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        (tmp / "data").mkdir(parents=True)
        splits: list[dict[str, Any]] = []
        features = None
        for split in SPLITS:
            rows = table.filter(pa.compute.equal(table["split"], split))
            if not len(rows):
                continue
            rows = _embed(data, rows, pictures)
            features = _features(rows.schema, pictures)
            meta = {b"huggingface": json.dumps({"info": {"features": _hf_metadata(features)}}).encode()}
            rel = f"data/{split}-00000-of-00001.parquet"
            pq.write_table(rows.replace_schema_metadata(meta), tmp / rel)
            splits.append(
                {
                    "name": split,
                    "pattern": f"data/{split}-*.parquet",
                    "file": rel,
                    "num_examples": len(rows),
                    "num_bytes": rows.nbytes,
                    "sha256": sha256((tmp / rel).read_bytes()),
                }
            )
        if features is None:
            raise DatasetError(f"{data} has no train or test scenes to export")
        size = sum((tmp / s["file"]).stat().st_size for s in splits)
        fields = {
            "name": name or card.get("name") or Path(str(data).rstrip("/")).name,
            "license": license,
            "splits": splits,
            "features": features,
            "masks": "mask" in pictures,
            "views": views,
            "download_size": size,
            "size_category": _size_category(len(table)),
            "scenes": len(table),
            "stable": int(pa.compute.sum(table["stable"]).as_py() or 0),
            "groups": sorted(set(table["group"].to_pylist())),
            "command": card.get("command", "(not recorded)"),
            "made_by": card.get("made_by", f"teeter {__version__}"),
            "index_sha256": (card.get("checksums") or {}).get("index.parquet", "(not recorded)"),
            "homepage": HOMEPAGE,
        }
        (tmp / "README.md").write_text(_card(fields))
        croissant = _croissant(fields)
        (tmp / "croissant.json").write_text(json.dumps(croissant, indent=2) + "\n")
        if out.exists():
            out.rmdir()  # empty, as checked first
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _not_inside(data: str | Path, out: Path) -> None:
    if not is_url(data):
        source = Path(data).resolve()
        if out.resolve() == source or source in out.resolve().parents:
            raise DatasetError(f"`out` {out} is inside the dataset {data}; give a folder outside it")


def _embed(data: str | Path, rows: Any, pictures: list[str]) -> Any:
    """``rows`` with each picture column's paths replaced by {bytes, path} structs of the PNGs."""
    import pyarrow as pa

    kind = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    for column in pictures:
        values = []
        for rel, digest in zip(rows[column].to_pylist(), rows[f"{column}_sha256"].to_pylist()):
            if rel is None:
                values.append(None)
                continue
            png = read_file(data, rel)
            if sha256(png) != digest:
                raise VerifyError(
                    f"{rel}: contents differ from the SHA-256 in the index; see teeter verify {data} --full"
                )
            values.append({"bytes": png, "path": rel})
        rows = rows.set_column(rows.schema.get_field_index(column), column, pa.array(values, kind))
    return rows


def _features(schema: Any, pictures: list[str]) -> list[dict[str, str]]:
    """Each column's ``datasets`` feature as the YAML card spells it ({name, key, dtype})."""
    import pyarrow as pa

    def dtype(t: Any) -> str:
        if pa.types.is_large_string(t) or pa.types.is_string(t):
            return "string"
        if pa.types.is_boolean(t):
            return "bool"
        if pa.types.is_null(t):
            return "'null'"
        if pa.types.is_floating(t):
            return "float64"
        return str(t)  # int64

    found = []
    for field in schema:
        if field.name in pictures:
            found.append({"name": field.name, "key": "dtype", "dtype": "image"})
        elif pa.types.is_list(field.type):
            found.append({"name": field.name, "key": "sequence", "dtype": dtype(field.type.value_type)})
        else:
            found.append({"name": field.name, "key": "dtype", "dtype": dtype(field.type)})
    return found


def _hf_metadata(features: list[dict[str, str]]) -> dict[str, Any]:
    """The features as ``datasets`` stores them in a parquet file's schema metadata."""

    def value(dtype: str) -> dict[str, str]:
        dtype = dtype.strip("'")
        return {"dtype": "large_string" if dtype == "string" else dtype, "_type": "Value"}

    meta: dict[str, Any] = {}
    for f in features:
        if f["dtype"] == "image":
            meta[f["name"]] = {"_type": "Image"}
        elif f["key"] == "sequence":
            meta[f["name"]] = {"feature": value(f["dtype"]), "_type": "Sequence"}
        else:
            meta[f["name"]] = value(f["dtype"])
    return meta


def _size_category(n: int) -> str:
    bounds = [(1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M")]
    return next((label for bound, label in bounds if n < bound), "1M<n<10M")


def _card(fields: dict[str, Any]) -> str:
    from jinja2 import Environment, PackageLoader, StrictUndefined

    env = Environment(loader=PackageLoader("teeter", "templates"), undefined=StrictUndefined)
    return env.get_template("hf_card.md").render(**fields)


def _croissant(fields: dict[str, Any]) -> dict[str, Any]:
    """Croissant 1.0 JSON-LD of the exported parquet files: one record set, a field per column."""
    types = {"string": "sc:Text", "bool": "sc:Boolean", "int64": "sc:Integer", "float64": "sc:Float"}
    record_fields = []
    for f in fields["features"]:
        if f["dtype"] == "'null'":
            continue  # a column this dataset leaves empty (masks off, no nudges)
        field: dict[str, Any] = {
            "@type": "cr:Field",
            "@id": f"scenes/{f['name']}",
            "name": f["name"],
            "dataType": "sc:ImageObject" if f["dtype"] == "image" else types[f["dtype"]],
            "source": {"fileSet": {"@id": "parquet-files"}, "extract": {"column": f["name"]}},
        }
        if f["dtype"] == "image":
            field["source"]["transform"] = {"jsonPath": "bytes"}
        if f["key"] == "sequence":
            field["repeated"] = True
        record_fields.append(field)
    return {
        "@context": CROISSANT_CONTEXT,
        "@type": "sc:Dataset",
        "conformsTo": "http://mlcommons.org/croissant/1.0",
        "name": fields["name"],
        "description": (
            f"{fields['scenes']} pictures of block towers labelled stable or not, made by "
            f"{fields['made_by']} with: {fields['command']}"
        ),
        "license": f"https://spdx.org/licenses/{fields['license']}.html",
        "url": fields["homepage"],
        "citeAs": CITATION,
        "version": "1.0.0",
        "distribution": [
            {
                "@type": "cr:FileObject",
                "@id": split["file"],
                "name": split["file"],
                "contentUrl": split["file"],
                "encodingFormat": "application/x-parquet",
                "sha256": split["sha256"],
            }
            for split in fields["splits"]
        ]
        + [
            {
                "@type": "cr:FileSet",
                "@id": "parquet-files",
                "name": "parquet-files",
                "encodingFormat": "application/x-parquet",
                "includes": "data/*.parquet",
            }
        ],
        "recordSet": [{"@type": "cr:RecordSet", "@id": "scenes", "name": "scenes", "field": record_fields}],
    }

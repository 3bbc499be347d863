"""The 100 real photos and their answers, downloaded from where they are published and laid out as
a photo folder that :func:`teeter.experiments.real.load_photos` reads (docs/real.md#getting-the-photos).

The photographs are Lerer, Gross and Fergus 2016's; this subset of 100, what each tower did and
the answers of 107 people and 5 vision-language models are Schulze Buschoff et al. 2025's, in
their GitHub repository ``lsbuschoff/multimodal`` (MIT licence). The manifest shipped beside this
module (``photos.json``, :data:`MANIFEST`) pins one commit of that repository and holds the
SHA-256 of every file read there and of every file written, so a download that is not those bytes
is refused and the folder made is byte for byte the one teeter's figures were measured on.

Upstream, the photos are ``eval/images/lerer100/N.png``; the labels and the models' answers are
the rows of experiment 3 ("Will this block tower fall?") in ``data/LERER_RESULTS_NEW.csv`` (``GT``
and one column per model, 0/1); the people's answers are ``data/tower_human_data.csv``, one row
per photo in that experiment's order (as the authors' notebook ``01_towers_analysis.ipynb`` pairs
them) and one column per person. :func:`convert` turns those two files into labels.csv,
humans.csv and vlms.csv.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import shutil
import urllib.error
import urllib.request
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from teeter.base.errors import TeeterError
from teeter.base.files import TEMP, process_alive, writable_folder
from teeter.experiments.photo_folder import HUMANS, IMAGES, LABELS, VLMS

MANIFEST = Path(__file__).with_name("photos.json")
"""The shipped manifest: the pinned commit, its raw-file URL and every file's SHA-256 and size."""

STABILITY_EXPERIMENT = "3"
"""LERER_RESULTS_NEW.csv's experiment 3 is the stability question (1 and 2 ask about colours)."""

VLM_NAMES = {
    "GPT-4V": "gpt-4v",
    "CLAUDE-3": "claude-3-opus",
    "FUYU": "fuyu-8b",
    "ADAPTER": "llama-adapter-v2",
    "OTTER": "otter",
}
"""Upstream's model columns and the names vlms.csv gives them, in vlms.csv's order."""

LICENCE = "LICENSE"
"""The upstream MIT licence, copied into the folder with the files it covers."""

LAYOUT = ("images", "answers", "humans", "licence")
"""The manifest's ``layout`` keys: upstream's photo folder, then its three files."""

TIMEOUT_S = 60


class FetchError(TeeterError, ValueError):
    """A download that cannot be used: unreachable, not the pinned bytes, or a folder in the way."""


@dataclass(frozen=True)
class Manifest:
    """What to download and what it must be: paths relative to ``url``, each with its digest."""

    repository: str
    commit: str
    url: str
    """The base the input paths are relative to (the pinned commit's raw files)."""
    layout: dict[str, str]
    """Upstream's ``images`` folder, ``answers`` and ``humans`` CSV files and ``licence``."""
    inputs: dict[str, dict[str, Any]]
    """Upstream path -> ``{"sha256", "bytes"}``."""
    outputs: dict[str, dict[str, Any]]
    """Path in the photo folder -> ``{"sha256", "bytes"}``."""


@dataclass(frozen=True)
class Fetched:
    """What :func:`fetch_photos` did."""

    folder: Path
    fetched: bool
    """False where the folder already held the verified files and nothing was downloaded."""
    photos: int
    source: str
    """``repository@commit``."""


def load_manifest(path: str | Path = MANIFEST) -> Manifest:
    """The manifest at ``path``; FetchError when it cannot be read or lacks a key."""
    try:
        raw = json.loads(Path(path).read_text())
        m = Manifest(**{k: raw[k] for k in ("repository", "commit", "url", "layout", "inputs", "outputs")})
    except OSError as e:
        raise FetchError(f"cannot read the manifest {path}: {e.strerror or e}") from None
    except (ValueError, KeyError, TypeError) as e:
        raise FetchError(f"{path} is not a photo manifest ({type(e).__name__}: {e})") from None
    if not isinstance(m.layout, dict) or set(LAYOUT) - set(m.layout):
        raise FetchError(f"the manifest {path} needs a layout naming {', '.join(LAYOUT)}")
    unlisted = [m.layout[k] for k in LAYOUT[1:] if m.layout[k] not in m.inputs]
    if unlisted:
        raise FetchError(f"the manifest {path} names {unlisted[0]} in its layout but not in its inputs")
    return m


def _digest(data: bytes) -> dict[str, Any]:
    return {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def convert(answers: bytes, humans: bytes) -> dict[str, bytes]:
    """labels.csv, vlms.csv and humans.csv (teeter's layout, :mod:`teeter.experiments.real`) from upstream's
    LERER_RESULTS_NEW.csv (``answers``) and tower_human_data.csv (``humans``); FetchError when
    they do not have upstream's columns or rows."""
    try:
        results = pd.read_csv(io.BytesIO(answers), dtype=str, keep_default_na=False)
        towers = results[results["Experiment"] == STABILITY_EXPERIMENT].reset_index(drop=True)
        image = towers["Image"] + ".png"
        labels = pd.DataFrame({"image": image, "falls": towers["GT"].astype(int)})
        vlms = pd.DataFrame({"image": image, **{ours: towers[up] for up, ours in VLM_NAMES.items()}})
        people = pd.read_csv(io.BytesIO(humans), index_col=0).astype("Int64")
    except (KeyError, ValueError, TypeError, pd.errors.ParserError) as e:
        raise FetchError(f"the answers are not in the upstream layout ({type(e).__name__}: {e})") from None
    if len(people) != len(labels):
        raise FetchError(
            f"{len(people)} rows of people's answers for {len(labels)} photos; they must pair up"
        )
    people.columns = [f"p{int(c):03d}" for c in people.columns]
    people.insert(0, "image", image.to_numpy())
    return {
        LABELS: labels.to_csv(index=False).encode(),
        HUMANS: people.to_csv(index=False).encode(),
        VLMS: vlms.to_csv(index=False).encode(),
    }


def _assemble(files: dict[str, bytes], manifest: Manifest) -> dict[str, bytes]:
    """The photo folder's files (path -> bytes) from the downloaded ``files``."""
    images = manifest.layout["images"].rstrip("/") + "/"
    folder = {LICENCE: files[manifest.layout["licence"]]}
    folder |= {f"{IMAGES}/{p[len(images) :]}": data for p, data in files.items() if p.startswith(images)}
    folder |= convert(files[manifest.layout["answers"]], files[manifest.layout["humans"]])
    return folder


def first_problem(folder: Path, manifest: Manifest) -> str | None:
    """The first of the manifest's files that ``folder`` lacks or holds other bytes of; None when
    it holds them all (other files beside them are allowed)."""
    for rel, want in manifest.outputs.items():
        path = folder / rel
        if not path.is_file():
            return f"{rel} is missing"
        if path.stat().st_size != want["bytes"] or _digest(path.read_bytes())["sha256"] != want["sha256"]:
            return f"{rel} differs from the verified file"
    return None


def _base_url(url: str) -> str:
    """``url`` without its trailing slash; a local folder as a file:// URL."""
    if "://" not in url:
        local = Path(url)
        if not local.is_dir():
            raise FetchError(
                f"`url` {url}: no such folder; give the upstream files' base URL or a local copy of them"
            )
        url = local.resolve().as_uri()
    return url.rstrip("/")


def _download(url: str, want: dict[str, Any], bar: Any) -> bytes:
    """The bytes at ``url``, refused unless they are ``want``'s size and SHA-256."""
    try:
        with urllib.request.urlopen(url, timeout=TIMEOUT_S) as response:
            chunks = []
            size = 0
            while size <= want["bytes"] and (chunk := response.read(1 << 16)):
                chunks.append(chunk)
                size += len(chunk)
                bar.update(len(chunk))
    except urllib.error.HTTPError as e:
        raise FetchError(f"cannot download {url}: HTTP {e.code} {e.reason}") from None
    except urllib.error.URLError as e:
        reason = getattr(e.reason, "strerror", None) or e.reason
        raise FetchError(f"cannot download {url}: {reason}; check `url` and the network") from None
    except (OSError, ValueError) as e:
        raise FetchError(f"cannot download {url}: {e}") from None
    data = b"".join(chunks)
    got = _digest(data)
    if got != {"sha256": want["sha256"], "bytes": want["bytes"]}:
        raise FetchError(
            f"{url} is not the pinned file (sha256 {got['sha256'][:12]}..., {got['bytes']} bytes; the "
            f"manifest says {want['sha256'][:12]}..., {want['bytes']} bytes); refused, nothing written"
        )
    return data


def _order(paths: Iterable[str], manifest: Manifest) -> list[str]:
    """The small answer files first, so a wrong source fails before the photos are downloaded."""
    first = [manifest.layout[k] for k in ("answers", "humans", "licence")]
    return first + sorted(p for p in paths if p not in first)


def _sweep(out: Path) -> None:
    """Remove the temporary folders that killed runs left beside ``out``."""
    if not out.parent.is_dir():
        return
    for p in out.parent.iterdir():
        m = TEMP.match(p.name)
        if m and m["name"] == out.name and p.is_dir() and not process_alive(int(m["pid"])):
            shutil.rmtree(p, ignore_errors=True)


def _write(out: Path, files: dict[str, bytes]) -> None:
    """``files`` written into a temporary folder beside ``out``, which then becomes ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        for rel, data in files.items():
            path = tmp / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            try:
                path.write_bytes(data)
            except OSError as e:
                e.filename = str(out / rel)
                raise
        if out.is_dir():
            out.rmdir()
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def fetch_photos(
    out: str | Path,
    url: str | None = None,
    *,
    manifest: str | Path = MANIFEST,
    progress: bool = True,
) -> Fetched:
    """Download the manifest's files from ``url`` (default: the manifest's, the pinned commit's raw
    files on GitHub; any URL urllib opens, file:// included, or a local folder laid out as the
    repository), check every one against its SHA-256, convert the answers (:func:`convert`) and
    write the photo folder ``out`` whole or not at all: images/, labels.csv, humans.csv, vlms.csv
    and the upstream LICENSE. A non-empty ``out`` is left as it is where it already holds the
    verified files (``fetched`` False, nothing downloaded) and refused where it does not, as is
    any download that is not the pinned bytes: FetchError, nothing written."""
    from tqdm import tqdm

    m = load_manifest(manifest)
    out = writable_folder(out)
    done = functools.partial(
        Fetched,
        out,
        photos=sum(rel.startswith(f"{IMAGES}/") for rel in m.outputs),
        source=f"{m.repository}@{m.commit}",
    )
    if out.is_dir() and any(out.iterdir()):
        problem = first_problem(out, m)
        if problem is None:
            return done(False)
        raise FetchError(
            f"`out` {out} is not empty and does not hold the verified photos ({problem}); give a new "
            "or empty folder"
        )
    base = _base_url(url or m.url)
    total = sum(v["bytes"] for v in m.inputs.values())
    files = {}
    with tqdm(
        total=total, unit="B", unit_scale=True, desc="photos", disable=not progress, leave=False
    ) as bar:
        for rel in _order(m.inputs, m):
            files[rel] = _download(f"{base}/{rel}", m.inputs[rel], bar)
    folder = _assemble(files, m)
    if set(folder) != set(m.outputs):
        extra = sorted(set(folder) ^ set(m.outputs))
        raise FetchError(f"the files made do not match the manifest's outputs (the first: {extra[0]})")
    for rel, data in folder.items():
        if _digest(data) != {k: m.outputs[rel][k] for k in ("sha256", "bytes")}:
            raise FetchError(
                f"{rel}, converted from the verified answers, differs from the manifest's; refused, "
                "nothing written (a pandas that writes CSV otherwise?)"
            )
    _sweep(out)
    _write(out, folder)
    return done(True)


def build_manifest(upstream: str | Path, repository: str, commit: str) -> dict[str, Any]:
    """The manifest of a local copy ``upstream`` of ``repository`` at ``commit`` (how photos.json
    was made, from a checkout of lsbuschoff/multimodal): the inputs' digests, and the outputs'
    from converting them here."""
    upstream = Path(upstream)
    layout = {
        "images": "eval/images/lerer100",
        "answers": "data/LERER_RESULTS_NEW.csv",
        "humans": "data/tower_human_data.csv",
        "licence": LICENCE,
    }
    answers = convert((upstream / layout["answers"]).read_bytes(), (upstream / layout["humans"]).read_bytes())
    names = pd.read_csv(io.BytesIO(answers[LABELS]))["image"]
    paths = [layout["answers"], layout["humans"], layout["licence"]]
    paths += [f"{layout['images']}/{name}" for name in sorted(names)]
    files = {p: (upstream / p).read_bytes() for p in paths}
    url = f"https://raw.githubusercontent.com/{repository}/{commit}"
    m = Manifest(repository, commit, url, layout, {p: _digest(d) for p, d in files.items()}, {})
    return {
        "what": f"The 100 real block-tower photos (Lerer, Gross and Fergus 2016) with the labels and the "
        f"answers of people and VLMs (Schulze Buschoff et al. 2025), as published in github.com/{repository} "
        "(MIT licence); teeter photos fetch checks every file against these digests",
        "repository": repository,
        "commit": commit,
        "url": url,
        "licence": "MIT",
        "layout": layout,
        "inputs": m.inputs,
        "outputs": {rel: _digest(data) for rel, data in sorted(_assemble(files, m).items())},
    }

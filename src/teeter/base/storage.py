"""Where dataset files live: a local folder or an fsspec URL (``s3://bucket/towers``, ``memory://...``).

One home for telling the two apart (:func:`is_url`), for opening a URL's filesystem
(:func:`url_fs`) and for the local folder that stages a URL dataset's ledgers
(:func:`staging_folder`), so the dataset, its checks and its shards read and write alike
(docs/scale.md). Torch-free, and fsspec is imported only when a path is opened.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any


def is_url(out: str | Path) -> bool:
    """Whether ``out`` names an fsspec URL (``s3://...``) rather than a local folder."""
    return "://" in str(out)


def url_fs(url: str | Path) -> tuple[Any, str]:
    """The fsspec filesystem of ``url`` (a URL or a local path) and its root path there, without
    a trailing slash."""
    import fsspec

    fs, root = fsspec.core.url_to_fs(str(url))
    return fs, root.rstrip("/")


def staging_folder(url: str) -> Path:
    """The local folder that holds the ledgers of a dataset being written to ``url`` (the same
    folder for the same URL, so a rerun resumes): $TEETER_STAGING or ~/.cache/teeter/staging."""
    root = os.environ.get("TEETER_STAGING") or Path.home() / ".cache" / "teeter" / "staging"
    return Path(root) / hashlib.sha256(url.rstrip("/").encode()).hexdigest()[:16]

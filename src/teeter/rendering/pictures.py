"""How any picture file becomes what a model sees: the one preprocessing, without torch.

Training (teeter.learn.feeds, from a folder or from shards), ``teeter predict`` and ``teeter experiment
real`` all prepare pictures with :func:`prepare`, so a photograph of any size and aspect reaches a
model exactly as a rendered tower does. The steps, in order (:data:`PREPROCESSING` says them in
words, for the records outputs keep):

1. turned upright by its EXIF orientation tag (a phone's portrait photo stored sideways);
2. transparency composited over white, then converted to RGB (greyscale and palette pictures
   become three equal or looked-up channels);
3. a non-square picture cropped to its centred square (the shorter side kept whole; the tower is
   assumed to stand near the middle, so crop it yourself if it does not);
4. resized bilinearly to the model's input size (``size`` None: left at its own size).

teeter's renders are square RGB without EXIF tags, so for them only step 4 does anything, and they
decode to the same bytes as before this module existed.
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

PREPROCESSING = (
    "turned upright by its EXIF orientation, transparency composited over white, converted to RGB, "
    "cropped to the centred square (shorter side kept whole), resized bilinearly to the model's "
    "input size"
)
"""The preprocessing in words, as results and reports record it."""

BACKDROP = (255, 255, 255)
"""What transparent pixels are composited over."""


RECORD_KEY = "teeter"
"""The PNG text chunk in which teeter's renderer records what a picture shows
(:func:`teeter.rendering.renderer.scene_record`: block count, family, group)."""


class TooLarge(ValueError):
    """A picture with more pixels than Pillow's decompression-bomb limit."""


def prepare(im: Any, size: int | None) -> Any:
    """The PIL picture ``im`` as a model sees it: upright, RGB, centre square, ``size`` px square."""
    from PIL import Image, ImageOps

    im = ImageOps.exif_transpose(im)
    if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
        rgba = im.convert("RGBA")
        im = Image.new("RGBA", rgba.size, (*BACKDROP, 255))
        im.alpha_composite(rgba)
    im = im.convert("RGB")
    w, h = im.size
    if w != h:
        side = min(w, h)
        left, top = (w - side) // 2, (h - side) // 2
        im = im.crop((left, top, left + side, top + side))
    if size and im.size != (size, size):
        im = im.resize((size, size), Image.BILINEAR)
    return im


def decode(path: str | Path | io.BytesIO, size: int | None) -> tuple[np.ndarray, tuple[int, int]]:
    """(uint8 3 x size x size array after :func:`prepare`, the picture's own (width, height)).

    TooLarge for a picture over Pillow's decompression-bomb limit; Pillow's own errors
    (UnidentifiedImageError, OSError, ...) for one that does not decode."""
    from PIL import Image

    limit = Image.MAX_IMAGE_PIXELS or 0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            opened = Image.open(path)
    except Image.DecompressionBombError:
        raise TooLarge(f"more than {2 * limit:,} pixels (at most {limit:,})") from None
    with opened as im:
        if limit and im.width * im.height > limit:
            raise TooLarge(f"{im.width}x{im.height} is {im.width * im.height:,} pixels (at most {limit:,})")
        own = im.size
        return np.asarray(prepare(im, size), dtype=np.uint8).transpose(2, 0, 1), own


def picture_record(path: str | Path | io.BytesIO) -> dict[str, Any] | None:
    """What a teeter render records about its tower (``blocks``, ``family``, ``group`` where
    known; its :data:`RECORD_KEY` text chunk), or None for a picture without one (a photograph, a
    JPEG, a render saved again by another program) or that cannot be read."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            text = im.info.get(RECORD_KEY)  # chunks before the pixel data; nothing is decoded
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError):
        return None
    try:
        record = json.loads(text) if text else None
    except ValueError:
        return None
    if not isinstance(record, dict) or not isinstance(record.get("blocks"), int):
        return None
    return record


__all__ = ["BACKDROP", "PREPROCESSING", "RECORD_KEY", "TooLarge", "decode", "picture_record", "prepare"]

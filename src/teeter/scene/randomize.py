"""Domain randomization: which picture factors vary from scene to scene, and by how much.

:class:`Randomize` is the dataset's setting (a strength per factor, 0 = off, 1 = the ranges below);
:func:`draw` turns it into one scene's *look*, a flat dict of numbers drawn from that candidate's
own picture stream (:func:`teeter.scene.tower.look_rng`), which is stored with the scene
(``meta.look``) and in the index (``look``), so a factor's effect can be measured scene by scene.
Every factor is drawn whatever the strengths (a factor that is off is drawn and then set to its
neutral value), so switching one factor off changes no other factor's draw, no tower and no label.

The factors and their ranges at strength 1 (docs/real.md):

==========  =================================================================================
size        the whole scene scaled by 1 +- 0.15 (blocks and positions alike: the labels are
            Bullet's for the scaled scene)
colour      block paint: each channel x 1 +- 0.08, brightness x 1 +- 0.15
light       key light azimuth +- 60 deg, elevation +- 20 deg, diffuse x 1 +- 0.35, ambient x 1 +- 0.25
backdrop    cloth texture pattern and wrinkle depth, tint per channel x 1 +- 0.03, brightness
            x 1 +- 0.12, the floor's far edge +- 0.08 of the picture height
camera      pitch +- 6 deg, distance (span) x 1 +- 0.15, field of view +- 6 deg, roll +- 3 deg
blur        Gaussian blur, sigma 0 to 0.8 % of the picture width
noise       Gaussian sensor noise, sigma 0 to 2.5 % of full scale
jpeg        JPEG compression at quality 30 to 95 (with probability 0.7; else none)
crop        a square crop of 78 to 100 % of the picture at a random place, resized back
==========  =================================================================================

:func:`post` applies the image-space factors (crop, blur, noise, JPEG) to a rendered picture;
the others are read by :func:`teeter.rendering.renderer.render`.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from teeter.base.errors import TeeterError

MAX_STRENGTH = 2.0


class RandomizeError(TeeterError, ValueError):
    """A randomization setting that cannot be read; the message names the valid ones."""


@dataclass(frozen=True)
class Randomize:
    """How strongly each picture factor varies (0 off, 1 the documented range, at most 2)."""

    size: float = 0.0
    colour: float = 0.0
    light: float = 0.0
    backdrop: float = 0.0
    camera: float = 0.0
    blur: float = 0.0
    noise: float = 0.0
    jpeg: float = 0.0
    crop: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            if not (ok and 0 <= v <= MAX_STRENGTH):
                raise RandomizeError(
                    f"randomize strength {f.name}={v!r} must be a number from 0 to {MAX_STRENGTH:g}"
                )

    @property
    def on(self) -> bool:
        return any(getattr(self, f.name) for f in fields(self))

    def spec(self) -> str:
        """The ``--randomize`` text that gives this setting back (``parse(r.spec()) == r``)."""
        if self == FULL:
            return "all"
        if not self.on:
            return "none"
        return ",".join(
            f.name if getattr(self, f.name) == 1 else f"{f.name}={getattr(self, f.name):g}"
            for f in fields(self)
            if getattr(self, f.name)
        )


FACTORS: tuple[str, ...] = tuple(f.name for f in fields(Randomize))
FULL = Randomize(**dict.fromkeys(FACTORS, 1.0))
NONE = Randomize()


def parse(spec: str) -> Randomize:
    """``all``, ``none``, or a comma list of factors, each ``name`` (strength 1) or ``name=S``;
    ``all,-colour,-light`` starts from all and leaves factors out. RandomizeError otherwise."""
    text = spec.strip()
    valid = f"valid: all, none, or a comma list of {', '.join(FACTORS)} (each optionally =STRENGTH, 0 to 2)"
    if text in ("all", "none"):
        return FULL if text == "all" else NONE
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise RandomizeError(f"empty randomization {spec!r}; {valid}")
    values: dict[str, float] = {}
    for part in parts:
        if part == "all":
            values.update(dict.fromkeys(FACTORS, 1.0))
            continue
        name, _, strength = part.partition("=")
        drop = name.startswith("-")
        name = name.lstrip("-").strip()
        if name not in FACTORS:
            raise RandomizeError(f"unknown randomization factor {name!r} in {spec!r}; {valid}")
        if drop:
            if strength:
                raise RandomizeError(f"{part!r}: a factor left out takes no strength; {valid}")
            values[name] = 0.0
            continue
        try:
            values[name] = float(strength) if strength else 1.0
        except ValueError:
            raise RandomizeError(f"strength {strength!r} of {name} is not a number; {valid}") from None
    return Randomize(**values)


def from_record(record: dict[str, Any] | None) -> Randomize:
    """The setting a card or config recorded (None, from before randomization existed: none)."""
    return Randomize(**record) if record else NONE


# --- one scene's look -----------------------------------------------------------------------

NEUTRAL: dict[str, float] = {
    "scale": 1.0,
    "paint_r": 1.0,
    "paint_g": 1.0,
    "paint_b": 1.0,
    "paint_gain": 1.0,
    "light_azimuth": 0.0,
    "light_elevation": 0.0,
    "light_diffuse": 1.0,
    "light_ambient": 1.0,
    "backdrop_seed": 0.0,
    "backdrop_wrinkle": 1.0,
    "backdrop_r": 1.0,
    "backdrop_g": 1.0,
    "backdrop_b": 1.0,
    "backdrop_gain": 1.0,
    "horizon": 0.0,
    "pitch": 0.0,
    "distance": 1.0,
    "fov": 0.0,
    "roll": 0.0,
    "blur": 0.0,
    "noise": 0.0,
    "noise_seed": 0.0,
    "jpeg": 0.0,
    "crop": 1.0,
    "crop_x": 0.5,
    "crop_y": 0.5,
}
"""Each look value with its factor off; ``jpeg`` 0 means no compression, else the quality."""


def draw(randomize: Randomize, rng: np.random.Generator) -> dict[str, float]:
    """One scene's look: every value drawn (in a fixed order), then scaled by its factor's strength."""

    def u(half: float) -> float:
        return float(rng.uniform(-half, half))

    raw = {
        "size": {"scale": 1 + u(0.15)},
        "colour": {
            "paint_r": 1 + u(0.08),
            "paint_g": 1 + u(0.08),
            "paint_b": 1 + u(0.08),
            "paint_gain": 1 + u(0.15),
        },
        "light": {
            "light_azimuth": u(60.0),
            "light_elevation": u(20.0),
            "light_diffuse": 1 + u(0.35),
            "light_ambient": 1 + u(0.25),
        },
        "backdrop": {
            "backdrop_seed": float(rng.integers(1, 2**31)),
            "backdrop_wrinkle": float(rng.uniform(0.3, 1.7)),
            "backdrop_r": 1 + u(0.03),
            "backdrop_g": 1 + u(0.03),
            "backdrop_b": 1 + u(0.03),
            "backdrop_gain": 1 + u(0.12),
            "horizon": u(0.08),
        },
        "camera": {"pitch": u(6.0), "distance": 1 + u(0.15), "fov": u(6.0), "roll": u(3.0)},
        "blur": {"blur": float(rng.uniform(0, 0.008))},
        "noise": {"noise": float(rng.uniform(0, 0.025)), "noise_seed": float(rng.integers(1, 2**31))},
        "jpeg": {"jpeg": float(rng.integers(30, 96)) if rng.random() < 0.7 else 0.0},
        "crop": {
            "crop": float(rng.uniform(0.78, 1.0)),
            "crop_x": float(rng.random()),
            "crop_y": float(rng.random()),
        },
    }
    look: dict[str, float] = {}
    for factor, values in raw.items():
        s = getattr(randomize, factor)
        for key, v in values.items():
            n = NEUTRAL[key]
            if key in ("backdrop_seed", "noise_seed"):
                look[key] = v if s else n
            elif key == "jpeg":
                look[key] = float(round(100 - (100 - v) * min(s, 1.0))) if s and v else 0.0
            else:
                look[key] = round(n + (v - n) * s, 6)
    return look


def post(rgb: np.ndarray, look: dict[str, Any], mask: np.ndarray | None = None) -> tuple[np.ndarray, Any]:
    """A rendered picture (and its block mask) after the look's crop, blur, noise and JPEG."""
    from PIL import Image, ImageFilter

    size = rgb.shape[0]
    im = Image.fromarray(rgb)
    crop = float(look.get("crop", 1.0))
    if crop < 1.0:
        side = crop * size
        x0 = float(look.get("crop_x", 0.5)) * (size - side)
        y0 = float(look.get("crop_y", 0.5)) * (size - side)
        box = (x0, y0, x0 + side, y0 + side)
        im = im.resize((size, size), Image.BILINEAR, box=box)
        if mask is not None:
            m = Image.fromarray((mask + 1).astype(np.uint8))
            mask = np.asarray(m.resize((size, size), Image.NEAREST, box=box)).astype(np.int16) - 1
    blur = float(look.get("blur", 0.0)) * size
    if blur > 0.05:
        im = im.filter(ImageFilter.GaussianBlur(blur))
    out = np.asarray(im)
    sigma = float(look.get("noise", 0.0))
    if sigma > 0:
        noise = np.random.default_rng(int(look.get("noise_seed", 0))).normal(0, sigma * 255, out.shape)
        out = np.clip(np.rint(out + noise), 0, 255).astype(np.uint8)
    quality = int(look.get("jpeg", 0))
    if quality:
        buf = io.BytesIO()
        Image.fromarray(out).save(buf, format="JPEG", quality=quality)
        out = np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))
    return np.ascontiguousarray(out), mask

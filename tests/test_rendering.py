"""Headless pictures: framing, the block-id mask, same scene same bytes, the paper's 800 px."""

import io
import math

import numpy as np
import pytest
from PIL import Image

from teeter.rendering import render
from teeter.scenes import Block, Scene

LYING = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))


def tower(x0: float = 0.0) -> Scene:
    return Scene(
        [
            Block((0.2, 0.2, 0.6), (x0, 0, 0.1), LYING),
            Block((0.2, 0.2, 0.6), (x0 + 0.1, 0, 0.3), LYING),
            Block((0.2, 0.2, 0.6), (x0 + 0.1, 0, 0.7)),
        ]
    )


def test_the_tower_is_centred_fills_the_frame_and_the_mask_names_its_blocks():
    pic = render(tower(), 96)
    assert pic.rgb.shape == (96, 96, 3) and pic.rgb.dtype == np.uint8
    seen = np.argwhere(pic.mask >= 0)
    assert set(np.unique(pic.mask)) == {-1, 0, 1, 2}
    (r0, c0), (r1, c1) = seen.min(axis=0), seen.max(axis=0)
    assert max(r1 - r0, c1 - c0) >= 0.75 * 96
    assert abs((r0 + r1) / 2 - 47.5) < 6 and abs((c0 + c1) / 2 - 47.5) < 6
    # the upright block is on top: the topmost block pixels belong to it
    assert pic.mask[r0, seen[seen[:, 0] == r0][0, 1]] == 2


def test_framing_follows_the_tower_wherever_it_stands():
    here, there = render(tower(0.0), 64), render(tower(5.0), 64)
    assert np.array_equal(here.mask, there.mask)


def test_blocks_share_one_wood_texture_not_colours():
    pic = render(tower(), 128)
    means = [pic.rgb[pic.mask == k].mean(axis=0) for k in range(3)]
    for m in means:
        assert m[0] > m[1] > m[2]  # warm wood tone on every block
    assert np.ptp([m[0] for m in means]) < 40


def test_same_scene_same_png_bytes_and_the_papers_size_works():
    a, b = render(tower(), 64).png(), render(tower(), 64).png()
    assert a == b
    big = Image.open(io.BytesIO(render(tower(), 800).png()))
    assert big.size == (800, 800) and big.mode == "RGB"


def test_out_of_range_size_is_refused():
    with pytest.raises(ValueError, match="16 to 2048"):
        render(tower(), 8)

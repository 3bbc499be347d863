"""Videos of the stored trajectories: each frame drawn by the dataset's own renderer and camera
(:func:`teeter.rendering.renderer.render`, the blocks at the trajectory's poses, the camera placed for the
tower at t = 0), so frame 0 is the dataset's picture byte for byte; H.264 MP4 through PyAV
(libx264, yuv420p, no system ffmpeg) and a contact strip PNG (first, middle and last frame).

``video(DIR, OUT)`` writes ``OUT/<scene_id>.mp4`` and ``OUT/<scene_id>-strip.png`` per scene;
:func:`scene_frames` and :func:`write_mp4` are the parts, for one scene or a notebook.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from teeter.base.errors import TeeterError

if TYPE_CHECKING:
    from teeter.physics.recorder import Trajectory
    from teeter.rendering.renderer import Rendering
    from teeter.scene.camera import Camera
    from teeter.scene.tower import Scene

INSTALL = "python3 -m pip install av (or teeter's extra: python3 -m pip install -e '.[video]')"


class VideoError(TeeterError, ValueError):
    """A video that cannot be made as asked (an odd size, an unknown scene, no PyAV)."""


def _av() -> Any:
    try:
        import av
    except ImportError:
        raise VideoError(f"videos need PyAV, which is not installed: {INSTALL}") from None
    return av


def check_size(size: Any) -> None:
    """VideoError unless ``size`` is an even whole number of px from 16 to 2048 (H.264's yuv420p
    halves the colour planes, so both sides must be even)."""
    if not (isinstance(size, int) and not isinstance(size, bool) and 16 <= size <= 2048 and size % 2 == 0):
        raise VideoError(f"the video size must be an even number of px from 16 to 2048 (got {size!r})")


def check_fps(fps: Any) -> None:
    """VideoError unless ``fps`` is a number above 0 and at most 1000."""
    ok = isinstance(fps, (int, float)) and not isinstance(fps, bool) and np.isfinite(fps)
    if not (ok and 0 < fps <= 1000):
        raise VideoError(f"the frame rate must be above 0 and at most 1000 fps (got {fps!r})")


def _checked(data: str | Path, size: int | None, fps: float | None) -> tuple[dict[str, Any], int]:
    """The dataset card's parameters and the video size (None: the dataset's picture size), once
    PyAV is there and ``size`` and ``fps`` are valid."""
    from teeter.data.datafolder import load_card

    _av()
    params = load_card(data).get("parameters", {})
    size = int(params.get("size", 0)) if size is None else size
    check_size(size)
    if fps is not None:
        check_fps(fps)
    return params, size


def scene_frames(
    scene: Scene, traj: Trajectory, size: int, camera: Camera | None = None
) -> Iterator[Rendering]:
    """One rendering per sample of ``traj``: ``scene``'s blocks at its poses, seen as the dataset
    sees ``scene`` (the camera placed for the tower at t = 0, so the view holds still)."""
    from teeter.rendering.renderer import render

    for k in range(len(traj)):
        yield render(traj.scene_at(scene, k), size, frame=scene, camera=camera)


def write_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: float) -> int:
    """Encode RGB ``frames`` (H x W x 3 uint8, even sides) as H.264 (libx264, yuv420p) to the MP4
    ``path``, atomically; return the number of frames."""
    from teeter.base.files import atomic_path

    av = _av()
    rate = Fraction(fps).limit_denominator(1001)
    n = 0
    with atomic_path(path) as tmp:
        with av.open(str(tmp), mode="w", format="mp4") as container:
            stream = None
            for rgb in frames:
                if stream is None:
                    stream = container.add_stream("libx264", rate=rate)
                    stream.height, stream.width = rgb.shape[:2]
                    stream.pix_fmt = "yuv420p"
                    stream.options = {"crf": "18"}
                container.mux(
                    stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24"))
                )
                n += 1
            if stream is not None:
                container.mux(stream.encode())
    return n


def strip(pictures: Sequence[np.ndarray]) -> np.ndarray:
    """The contact strip: the first, middle and last of ``pictures`` side by side."""
    k = len(pictures)
    return np.hstack([pictures[0], pictures[k // 2], pictures[k - 1]])


def scene_video(
    scene: Scene,
    traj: Trajectory,
    out: str | Path,
    *,
    size: int,
    fps: float | None = None,
    camera: Camera | None = None,
    strip_png: str | Path | None = None,
) -> int:
    """Write ``scene``'s video along ``traj`` to the MP4 ``out`` (``fps`` None: the trajectory's
    rate, real time) and, with ``strip_png``, its contact strip; return the number of frames."""
    from teeter.base.files import atomic_write
    from teeter.rendering.renderer import to_png

    check_size(size)
    fps = traj.rate if fps is None else fps
    check_fps(fps)
    pictures = [r.rgb for r in scene_frames(scene, traj, size, camera)]
    n = write_mp4(out, pictures, fps)
    if strip_png is not None:
        atomic_write(strip_png, to_png(strip(pictures)))
    return n


def video(
    data: str | Path,
    out: str | Path,
    *,
    scenes: Sequence[str] | None = None,
    size: int | None = None,
    fps: float | None = None,
    progress: bool = True,
) -> list[Path]:
    """Render the stored trajectories of the dataset folder ``data`` to ``out/<scene_id>.mp4`` and
    ``out/<scene_id>-strip.png``, for ``scenes`` (default: every scene of the table), at ``size``
    px (default the dataset's, so frame 0 is its picture) and ``fps`` (default the trajectories'
    rate); return the MP4 paths. Every argument is checked before anything is written."""
    from tqdm.auto import tqdm

    from teeter.data.datafolder import load_index
    from teeter.data.trajectories import by_scene, load_trajectories
    from teeter.scene.tower import scene_from_dict

    params, size = _checked(data, size, fps)
    trajs = by_scene(load_trajectories(data))
    known = list(trajs)
    wanted = known if scenes is None else list(dict.fromkeys(scenes))
    missing = [s for s in wanted if s not in set(known)]
    if missing:
        raise VideoError(f"scene {missing[0]} has no trajectory in {data} ({len(known)} scenes have one)")
    if not wanted:
        raise VideoError("no scene to make a video of")
    index = load_index(data).set_index("scene_id")
    camera = dataset_camera(params)
    out = Path(out)
    written = []
    for sid in tqdm(wanted, desc="videos", unit="video", disable=not progress):
        scene = scene_from_dict(json.loads(index.loc[sid, "scene"]), check=False)
        target = out / f"{sid}.mp4"
        scene_video(
            scene,
            trajs[sid],
            target,
            size=size,
            fps=fps,
            camera=camera,
            strip_png=out / f"{sid}-strip.png",
        )
        written.append(target)
    return written


def dataset_camera(params: dict[str, Any]) -> Camera:
    """The camera a dataset's pictures were taken through, from its card's parameters."""
    from teeter.data.rerender import LEGACY_CAMERA
    from teeter.scene.camera import Camera

    return Camera(**params.get("camera", LEGACY_CAMERA))


def dataset_scene_video(
    data: str | Path,
    scene_id: str,
    out: str | Path,
    *,
    size: int | None = None,
    fps: float | None = None,
    strip_png: str | Path | None = None,
) -> int:
    """Write one scene's video of the dataset folder ``data`` to ``out`` (its trajectory from the
    dataset's table, or simulated again as it was labelled where there is none); ``size`` None is
    the dataset's picture size. Return the number of frames."""
    from teeter.data.datafolder import get_scene
    from teeter.data.trajectories import trajectories_for

    params, size = _checked(data, size, fps)
    scene = get_scene(data, scene_id)
    traj = trajectories_for(data, [scene_id])[scene_id]
    return scene_video(
        scene, traj, out, size=size, fps=fps, camera=dataset_camera(params), strip_png=strip_png
    )

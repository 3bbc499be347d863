"""teeter: visual physical-stability prediction for block towers (Li et al., "To Fall Or Not To Fall").

The stages are subpackages, data flowing one way (docs/architecture.md): ``teeter.scene`` ->
``teeter.physics`` -> ``teeter.rendering`` -> ``teeter.data`` -> ``teeter.judge`` / ``teeter.learn`` ->
``teeter.experiments`` / ``teeter.study`` -> ``teeter.cli``, over ``teeter.base``; each is reachable
as ``teeter.<stage>`` without an import of its own. The most used calls are also here:
``teeter.load_scene``, ``teeter.simulate``, ``teeter.render``, ``teeter.generate``,
``teeter.load_index``, and ``teeter.TowerDataset`` (a dataset folder as a torch Dataset),
``teeter.load_model`` (a run folder or a shipped checkpoint) and ``teeter.predict`` (p_fall for
picture files); ``teeter.learn.models.get("paper")`` loads a shipped model by name. Everything is
imported when first asked for, so ``import teeter`` (and ``dir(teeter)``) loads no torch.
"""

from functools import lru_cache
from importlib import import_module
from pkgutil import iter_modules
from typing import Any

from teeter.base import moved as _moved

__version__ = "0.1.0"

_SHORTCUTS = {
    "load_scene": "scene.tower",
    "Scene": "scene.tower",
    "Block": "scene.tower",
    "simulate": "physics.simulation",
    "render": "rendering.renderer",
    "generate": "data.dataset",
    "GenerateConfig": "data.genconfig",
    "load_index": "data.datafolder",
    "TowerDataset": "learn.towerdataset",
    "load_model": "learn.inference",
    "predict": "learn.inference",
}
"""Shortcut name -> the module that defines it, imported when the name is first asked for."""

_MODULES = tuple(sorted(m.name for m in iter_modules(__path__) if not m.name.startswith("_")))
"""The package's stages (subpackages), as ``teeter.<stage>`` reaches them."""

_moved.install()

__all__ = ["__version__", "git_commit", "versions", *_SHORTCUTS]


def versions(*packages: str) -> dict[str, Any]:
    """teeter's, Python's and the named distributions' versions and the code's git commit
    (:func:`git_commit`): the record every output keeps."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, Any] = {"teeter": __version__, "python": platform.python_version()}
    for name in packages:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    out["git"] = git_commit()
    return out


def git_commit() -> dict[str, Any] | None:
    """The commit of the checkout teeter runs from and whether its tracked files differ from it
    (``dirty``), so a number can be traced to the code that made it; None for an install that is
    not a git checkout (a wheel) or where git is missing."""
    found = _read_git()
    return dict(found) if found else None


@lru_cache(maxsize=1)
def _read_git() -> dict[str, Any] | None:
    import subprocess
    from pathlib import Path

    here = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        done = subprocess.run(["git", "-C", str(here), *args], capture_output=True, text=True, timeout=20)
        if done.returncode:
            raise OSError(done.stderr.strip())
        return done.stdout.strip()

    try:
        top = Path(git("rev-parse", "--show-toplevel"))
        if not (top / "pyproject.toml").is_file() or here.parent.parent != top:
            return None  # installed into some other project's tree
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": dirty}


def __getattr__(name: str) -> Any:
    if name in _SHORTCUTS:
        return getattr(import_module(f".{_SHORTCUTS[name]}", __name__), name)
    if name in _MODULES:
        return import_module(f".{name}", __name__)
    if name in _moved.MOVED:
        return _moved.moved_module(name)
    raise AttributeError(f"module 'teeter' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The public names (:data:`__all__`) and stages, for ``dir(teeter)`` and tab completion,
    without importing any of them."""
    return sorted({*__all__, *_MODULES})

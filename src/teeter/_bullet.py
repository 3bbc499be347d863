"""pybullet, imported without the build-time banner it prints at import (noise on every
command's output, and errors must be one line)."""

import os
import sys

try:
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        import pybullet as pb
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
except OSError:
    import pybullet as pb

__all__ = ["pb"]

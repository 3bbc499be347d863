"""The stability classifiers by name: the networks of :mod:`teeter.learn.networks` (towernet, LeNet,
torchvision's, each wrapped in :class:`StabilityNet` with its own input normalisation), the model
names and sizes of :mod:`teeter.learn.trainconfig`, and :func:`get`, a shipped model loaded by name.

The networks live in :mod:`teeter.learn.networks`, below the loader (:mod:`teeter.learn.inference`) that
builds them from a checkpoint; this module sits above both, so that ``teeter.learn.models.get`` loads a
model without an import circle.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from teeter.learn.networks import IMAGENET_MEAN as IMAGENET_MEAN
from teeter.learn.networks import IMAGENET_STD as IMAGENET_STD
from teeter.learn.networks import PLAIN_MEAN as PLAIN_MEAN
from teeter.learn.networks import PLAIN_STD as PLAIN_STD
from teeter.learn.networks import FallDecoder as FallDecoder
from teeter.learn.networks import LeNet as LeNet
from teeter.learn.networks import StabilityNet as StabilityNet
from teeter.learn.networks import TowerNet as TowerNet
from teeter.learn.networks import build_model as build_model
from teeter.learn.networks import check_pretrained as check_pretrained
from teeter.learn.networks import count_parameters as count_parameters
from teeter.learn.networks import weights_file as weights_file
from teeter.learn.trainconfig import DEFAULT_MODEL as DEFAULT_MODEL
from teeter.learn.trainconfig import DEFAULT_SIZE as DEFAULT_SIZE
from teeter.learn.trainconfig import MODEL_NAMES as MODEL_NAMES
from teeter.learn.trainconfig import SPECS as SPECS
from teeter.learn.trainconfig import TARGETS as TARGETS
from teeter.learn.trainconfig import ModelError as ModelError
from teeter.learn.trainconfig import ModelSpec as ModelSpec
from teeter.learn.trainconfig import check_target as check_target
from teeter.learn.trainconfig import default_size as default_size

if TYPE_CHECKING:
    from teeter.learn.inference import TrainedModel


def get(name: str, device: str | torch.device = "cpu") -> TrainedModel:
    """The shipped model ``name`` (``teeter models`` lists them), loaded: torchvision's
    ``get_model`` for teeter's checkpoints. ``get("paper").predict(["tower.png"])`` gives p_fall.
    A name that is not shipped is a :class:`teeter.learn.checkpoints.CheckpointError` listing the
    shipped ones; a run folder or .pt file loads with :func:`teeter.load_model`."""
    from teeter.learn.checkpoints import CheckpointError, shipped
    from teeter.learn.inference import load_model

    table = shipped()
    if name not in table:
        names = ", ".join(table) or "none"
        raise CheckpointError(
            f"no shipped model {name!r}; shipped models: {names} (for a run folder or .pt file use "
            "teeter.load_model)"
        )
    return load_model(name, device)

"""Learning from pictures (torch lives here and above only): what a training run is
(:mod:`~teeter.learn.trainconfig`, torch-free), pictures to tensors (:mod:`~teeter.learn.feeds`,
:mod:`~teeter.learn.foldercache`, :mod:`~teeter.learn.mirrored`, :mod:`~teeter.learn.shardstream`,
:mod:`~teeter.learn.towerdataset`), the networks (:mod:`~teeter.learn.networks`, by name in
:mod:`~teeter.learn.models`), training (:mod:`~teeter.learn.training`, :mod:`~teeter.learn.trainloop`,
:mod:`~teeter.learn.runfolder`, :mod:`~teeter.learn.devices`), prediction
(:mod:`~teeter.learn.inference`) and the shipped models (:mod:`~teeter.learn.checkpoints`)."""

from teeter.base.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "TrainConfig": "trainconfig",
        "TowerDataset": "towerdataset",
        "train": "trainloop",
        "load_model": "inference",
        "predict": "inference",
        "TrainedModel": "inference",
    },
)

"""A dataset on disk or in object storage, without torch: what it is (:mod:`~teeter.data.genconfig`),
its folder and index (:mod:`~teeter.data.datafolder`), its making (:mod:`~teeter.data.dataset`,
:mod:`~teeter.data.ledger`, :mod:`~teeter.data.workers`), its checks (:mod:`~teeter.data.verify`),
shards (:mod:`~teeter.data.shards`), re-rendering (:mod:`~teeter.data.rerender`), pictures for people
(:mod:`~teeter.data.views`) and export for others' tools (:mod:`~teeter.data.export`)."""

from teeter.base.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "generate": "dataset",
        "GenerateConfig": "genconfig",
        "load_index": "datafolder",
        "get_scene": "datafolder",
        "DatasetError": "datafolder",
        "require_verified": "verify",
        "export_hf": "export",
    },
)

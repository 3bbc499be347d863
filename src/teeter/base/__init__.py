"""What every stage stands on: user errors (:mod:`~teeter.base.errors`), files written whole
(:mod:`~teeter.base.files`, :mod:`~teeter.base.json_files`), the report writer
(:mod:`~teeter.base.report`), run identities (:mod:`~teeter.base.identity`), fsspec URLs
(:mod:`~teeter.base.storage`) and the packages' lazy exports (:mod:`~teeter.base.exports`)."""

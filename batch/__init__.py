"""``sonar-batch``: proposals for whole survey archives on one machine or a Dask cluster, as Parquet.

config.py (BatchConfig = the flags) · inputs.py (INPUTs -> recordings -> chunks) · chunks.py (the
worker side: one engine per worker, a chunk seeks to its first frame) · store.py (the Parquet
datasets, atomic per-chunk files, batch.json) · cluster.py (LocalCluster or ``--scheduler``, the
bounded submission) · progress.py · cli.py · errors.py. Needs the ``batch`` extra (dask[distributed],
pyarrow); ``sonar_proposals.runtime`` never imports this package.
"""

"""Campaigns: many in-process flights over sampled factors, on dask.distributed, into a Parquet dataset.

- ``spec``: the campaign file (factors and how to sample them) into a list of ``Flight`` records.
- ``flight``: one flight from its record (``run_flight``), the row it gives, the command that reproduces it.
- ``store``: one Parquet file per finished flight under ``DIR/flights`` (a killed campaign resumes from them).
- ``runner``: the flights on a ``LocalCluster`` or an existing scheduler, with a progress line.
- ``report``: reductions against ``off`` of the same condition, per law and factor group; failures; plots.
"""

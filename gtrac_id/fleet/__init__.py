"""Many logs: the per-log tasks, the runner (process pool or Dask), the decode cache, the dataset."""

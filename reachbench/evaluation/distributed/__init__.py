"""Rollouts on dask.distributed workers: the pool that splits them into blocks, and the
fields shipped to the workers as plain data."""

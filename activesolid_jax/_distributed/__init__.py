"""Sweeps: batched parameter sweeps on one device and on a Dask cluster."""

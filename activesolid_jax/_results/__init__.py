"""Results and I/O: trajectories as netCDF, atomic writes, the run configuration."""

"""Inference: fits to tracks and PIV, the observation readers, screening and least squares."""

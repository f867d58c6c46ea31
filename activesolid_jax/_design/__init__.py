"""Inverse design: the design loop and its losses."""

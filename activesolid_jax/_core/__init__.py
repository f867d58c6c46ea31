"""Core: grids and maps (the domain interface), geometry, stress, validation, solutions and the
shared solvers.
"""

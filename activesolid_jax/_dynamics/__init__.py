"""Dynamics: the active tension dynamics and the adiabatic flow, rate bases, worked examples."""

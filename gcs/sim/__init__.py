"""The offline simulation: a strategy flying the plant (linear or the nonlinear rigid
body), one mission run with its figures, and the run's results folder and PNGs.

Uses the numerical core only; :mod:`gcs.studies` and the command line use it.
"""

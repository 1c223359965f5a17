"""Signals for tests and benchmarks (pure): steady states of the slow flow
(:mod:`~gyro_ident.testing.signals`) and full-equation signals with noise
(:mod:`~gyro_ident.testing.full_signals`). Shared by tests/ and bench/, so neither
imports the other."""

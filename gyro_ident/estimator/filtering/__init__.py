"""The dynamic readout: the sense-envelope model (D1)–(D6) and the IMM of extended Kalman
filters that follows it (numba kernels), and the blocks-to-estimates stage around it (pure)."""

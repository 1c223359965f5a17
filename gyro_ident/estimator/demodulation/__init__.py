"""Demodulation and the quasi-static identification: the streaming lock-in of the drive
and sense channels, the block identification by (88), (87) and (61)+(63), the quasi-static
rate and its Kalman filter (pure)."""

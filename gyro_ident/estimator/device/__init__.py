"""Device identification: the pilot-tone lock-in and (E10), the quadrature and σ2 split
(E12), (E16), c1 from the AGC effort (E11), the trends (E13) and the streaming stage that
runs them per chunk and fills the published device fields (pure)."""

"""The pure estimator core: demodulation, identification, Kalman filter, warnings, pipeline.

Modules: ``demod`` (lock-in blocks), ``identify`` ((87), (88), (61)+(63)), ``kalman``
(rate filter), ``warnings``, ``state`` (configuration, records, per-gyro state),
``quasistatic`` (per-block estimates), ``pipeline`` (``step``: chunk checks and
segments), ``signals`` (steady test signals).

No Zenoh here: the node decodes a chunk, calls :func:`pipeline.step`, encodes the
estimates and publishes them.
"""

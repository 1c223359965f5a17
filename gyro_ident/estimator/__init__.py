"""The pure estimator core: demodulation, identification, Kalman filter, warnings, pipeline.

No Zenoh here: the node decodes a chunk, calls :func:`pipeline.step`, encodes the
estimates and publishes them.
"""

"""The wire contract (pure, no Zenoh): binary signal chunks, key names, JSON messages.

Modules
-------
wire
    The binary signal-chunk format (header, samples, attachment) and its decoder faults.
keys
    Every key expression: builders and parsers of ``gyro/<id>/...`` and liveliness keys.
messages
    The versioned pydantic JSON messages and the generator of their JSON schemas.
"""

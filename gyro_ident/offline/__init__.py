"""Pure tools that work on files and recorded data (no Zenoh).

Modules
-------
recording
    The MCAP recording layout: writer, readers, raw Zenoh sample frames.
report
    Estimate-vs-truth statistics, figures and Allan deviation of a recording.
scenario
    The demo's scripted scenario, its phase statistics and its plot.
"""

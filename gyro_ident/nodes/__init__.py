"""The Zenoh shells: the only package of ``gyro_ident`` that imports Zenoh.

Modules
-------
session
    The one place that opens Zenoh sessions; the shared ``--mode/--connect/--listen/
    --zenoh-config`` options.
runtime
    Node start-up shared by every command: logging, SIGINT/SIGTERM stop event.
estimator
    The estimator node: subscribe to signals, step the pure estimator, publish rates.
fleet
    Fleet membership over liveliness tokens and the fleet-aware estimator.
recorder, replayer
    MCAP recording of live traffic and its faithful replay.
demo
    The ``gyro-ident demo`` orchestration: subprocesses, live view, recording.
"""

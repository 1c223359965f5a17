"""The simulator's engines (pure: no Zenoh): the equations of motion (10)–(11) with the
device errors (E1)–(E2) integrated by the ``full`` engine or the slow flow (50)–(56) by
``msm``, the drive electronics, noise, profiles, and :class:`~gyro_ident.sim.simulation.
GyroSimulation`, which turns a configuration into chunks. ``gyro-sim`` (``sim_node``) is
the node around them; the offline tools (``gyro-ident characterize``) run them directly.
"""

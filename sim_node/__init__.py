"""gyro-sim: the simulator node (Zenoh shell) around the engines of :mod:`gyro_ident.sim`."""

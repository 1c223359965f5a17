"""gyro-sim: the simulator node and its (pure) simulation engines."""

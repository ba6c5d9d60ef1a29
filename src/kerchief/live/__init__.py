"""Real-time use: the live runner, live sources and the wrist state fed from CAN: the same
measuring stage as process, wired to real-time sources."""

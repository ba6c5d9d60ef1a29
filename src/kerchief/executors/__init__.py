"""Run one function over many items (sessions, grid points): a local process pool or Ray."""

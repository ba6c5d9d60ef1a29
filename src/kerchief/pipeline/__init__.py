"""The measuring stage and the work around it: prepare a session, measure its frames, process
one session, batch many, compare with the simulator, write the report."""

"""Where records go: the metrics table, the mask store, the Rerun recording and viewers."""

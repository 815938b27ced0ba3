"""The console's widgets, one per module, each with its drawing as a pure function."""

"""The shared core: configs, schema, geometry, I/O and errors; it imports no layer above it."""

"""Recordings of runs as MCAP files (Foxglove schemas, JSON encoding): writing and reading back."""

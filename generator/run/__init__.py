"""Orchestration: flight capture, the generation run (resume, shards, merge), backends, preview."""

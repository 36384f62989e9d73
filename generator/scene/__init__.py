"""The pure world description of a flight: town, traffic, swarm and rig (numpy + explicit rng).

Nothing here imports MuJoCo, the exporters or the orchestration (docs/contracts.md).
"""

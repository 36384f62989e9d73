"""Inputs and encoding: one agent's camera batch, its images lifted to a BEV feature map, and the
BEV frames and warps that move maps between agents' grids."""

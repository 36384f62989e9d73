"""Inference and evaluation: the one predictor, the scorer's sweeps, and the explanation panels."""

"""Where2comm collaborative detector and the paper's baselines (PyTorch)."""

"""Training: the objective (loss, curriculum, schedule) and the one training loop."""

"""Feature fusion at the ego: confidence-aware multi-head attention with sensor positional
encoding."""

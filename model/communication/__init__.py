"""Communication: spatial confidence, selection under a budget, messages packed and unpacked, and
the byte accounting of everything any method sends."""

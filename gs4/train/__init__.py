"""Training loops, losses and checkpoints of GS4's networks."""

"""Tuning the controller's gains and RBF structure: the loss over scenario sets, the gradient
and CMA-ES methods, checkpoints."""

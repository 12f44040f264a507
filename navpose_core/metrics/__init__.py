"""Evaluation metrics: the NOCS pose protocol (numpy, reference-exact) and torchmetrics metrics."""

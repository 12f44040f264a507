"""Paper-figure experiments (issue 9); see experiments/README.md."""

"""NOCS / REAL275 input and output: the REAL275 test set with Chen et al.'s detections, and the export of
results in the NOCS ``results_*.pkl`` layout (pickles are read by :mod:`navpose_core.safe_pickle`)."""

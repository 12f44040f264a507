"""NOCS / REAL275 input and output: a safe pickle reader, the REAL275 test set with Chen et al.'s
detections, and the export of results in the NOCS ``results_*.pkl`` layout."""

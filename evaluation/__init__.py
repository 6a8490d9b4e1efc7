"""evaluation: the sonar simulator with ground truth (``evaluation.sim``) and the metrics (``evaluation.metrics``)."""

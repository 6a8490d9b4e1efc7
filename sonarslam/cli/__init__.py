"""The ``sonarslam`` command line (``sonarslam.cli.main``): the top layer, the only one that imports the
pipeline, the evaluation and the robot client together."""
from .main import app, main

__all__ = ["app", "main"]

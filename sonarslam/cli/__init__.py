"""The ``sonarslam`` command line (``sonarslam.cli.commands``): the top layer, the only one that imports the
pipeline, the evaluation and the robot client together."""
from .commands import app, main

__all__ = ["app", "main"]

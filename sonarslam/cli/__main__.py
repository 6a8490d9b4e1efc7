"""``python -m sonarslam.cli``: the same as the ``sonarslam`` console script."""
from .main import app

app(prog_name="sonarslam")

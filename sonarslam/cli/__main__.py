"""``python -m sonarslam.cli``: the same as the ``sonarslam`` console script."""
from .commands import main

main()

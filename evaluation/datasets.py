"""Where the public datasets are: the one lookup of the datasets root.

The root is the folder that holds ``freiburg/``, ``sparse_tof_crazyflie/``, ``sonar_udacity_pioneer8/`` ...
(README.md, "Datasets", says where to get each one). First match: an explicit path (``--datasets``), the environment
variable ``SONARSLAM_DATASETS``, then ``shared/datasets`` beside the working directory's parent or beside
the repository (the lab machine's layout).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

ENV_VAR = "SONARSLAM_DATASETS"


def env_datasets_root() -> Optional[Path]:
    """``$SONARSLAM_DATASETS`` (``~`` expanded), or None when it is unset or empty."""
    env = os.environ.get(ENV_VAR)
    return Path(env).expanduser() if env else None


def default_datasets_root(explicit: Optional[str | Path] = None) -> Path:
    """``explicit`` if given, else ``$SONARSLAM_DATASETS``, else ``shared/datasets`` next to the working
    directory's parent or the repository's (the last candidate when neither exists)."""
    if explicit is not None:
        return Path(explicit).expanduser()
    env = env_datasets_root()
    if env is not None:
        return env
    cands = [Path.cwd().parent / "shared" / "datasets",
             Path(__file__).resolve().parents[1].parent / "shared" / "datasets"]
    return next((c for c in cands if c.is_dir()), cands[-1])

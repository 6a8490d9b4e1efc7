"""``python -m sonarslam.evaluation.sim``: regenerate the world files in ``worlds/`` from the scenario builders."""
from .scenarios import write_world_files

for path in write_world_files():
    print("wrote", path)

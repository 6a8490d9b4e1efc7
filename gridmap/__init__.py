"""gridmap: log-odds occupancy grids, the thesis' inverse sonar model and its compiled fusion kernel, and map
export (pure: arrays in, arrays out)."""
from .config import GridConfig, SonarModelConfig
from .export import (MapFormatError, load_map_server, map_yaml_text, parse_map_yaml, parse_pgm, png_bytes,
                     png_image, to_map_server, trinary_from_image, trinary_to_pgm_bytes)
from .fusion import fuse_into_grid, fuse_readings, fusion_backend
from .grid import OccupancyGrid, logodds_to_prob, prob_to_logodds
from .sonar_model import SonarModelParams, cone_bounding_boxes, inverse_sonar_model, model_cells

__all__ = [
    "GridConfig", "SonarModelConfig", "OccupancyGrid", "logodds_to_prob", "prob_to_logodds",
    "SonarModelParams", "inverse_sonar_model", "model_cells", "cone_bounding_boxes",
    "fuse_readings", "fuse_into_grid", "fusion_backend",
    "MapFormatError", "load_map_server", "map_yaml_text", "parse_map_yaml", "parse_pgm", "png_bytes",
    "png_image", "to_map_server", "trinary_from_image", "trinary_to_pgm_bytes",
]

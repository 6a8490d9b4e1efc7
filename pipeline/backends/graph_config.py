"""Configuration of the graph back-end (filled in by the graph back-end's owner)."""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class GraphConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

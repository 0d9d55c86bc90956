"""Service configuration (the only non-API module allowed to import pydantic)."""

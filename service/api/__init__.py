"""HTTP boundary: the only package (with service/core/config.py) that imports fastapi/pydantic."""

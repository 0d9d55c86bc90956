"""Scripts that run in the vendor venv (Python 3.10, scripts/vendor-venv.sh), not in pytest."""

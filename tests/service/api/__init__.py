"""Tests (package so that `tests.helpers` imports from every test module)."""

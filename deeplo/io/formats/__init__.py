"""Readers for the raw dataset formats (one module per format)."""

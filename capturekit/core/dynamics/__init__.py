"""Relative orbital dynamics."""

"""Numerics, models and typed records; no file formats, no CLI, no simulator bindings."""

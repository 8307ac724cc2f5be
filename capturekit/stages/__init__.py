"""Pipeline stages: plain functions that wire core models to io formats."""

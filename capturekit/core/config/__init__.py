"""Scenario and pipeline parameters as typed, validated records."""

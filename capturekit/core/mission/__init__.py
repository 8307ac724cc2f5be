"""Mission-level records: the ground truth, the scene at an instant, mission events and
pose-error metrics."""

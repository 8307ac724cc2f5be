"""Monte Carlo campaigns: dispersions as data, per-run parameters, statistics."""

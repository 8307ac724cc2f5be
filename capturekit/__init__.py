"""capturekit: rendezvous and robotic capture of a non-cooperative satellite (Xu et al. 2010)."""

__version__ = "0.1.0"

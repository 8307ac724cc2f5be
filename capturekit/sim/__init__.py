"""The physics layer: DART models of the chaser and target and the simulation loop.

Imported only inside stage functions: dartpy is heavy and ``capturekit --help`` stays fast.
"""

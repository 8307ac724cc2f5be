"""Pose extraction from stereo images (OpenCV): the paper's algorithm and better ones.

Imported only inside stage functions: OpenCV is heavy and ``capturekit --help`` stays fast.
"""

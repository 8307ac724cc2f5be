"""Offscreen rendering of the camera images (moderngl, headless EGL).

Imported only inside stage functions: OpenGL set-up is heavy and ``capturekit --help``
stays fast.
"""

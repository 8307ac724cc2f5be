"""Frames, rotations and transforms; the solids of the chaser and the target; their meshes."""

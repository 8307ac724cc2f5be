"""The target's capture feature (the triangular support) and the frames built on it."""

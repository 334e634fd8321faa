"""The error every scene loader raises for a file it cannot load."""


class SceneError(ValueError):
    """A scene cannot be loaded; the message names the file (and line, where known)."""

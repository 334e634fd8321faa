"""The error every scene loader raises for a file it cannot load."""
from ..core.errors import UserError


class SceneError(UserError):
    """A scene cannot be loaded; the message names the file (and line, where known)."""

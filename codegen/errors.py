"""The one exception type a user can cause (bad spec, bad URDF, unreachable surface)."""


class SpecError(Exception):
    """A problem in the user's input. The message names the field and how to mend it;
    the CLI prints it on one line and exits with status 2."""

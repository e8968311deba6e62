"""Domain errors. The CLI turns every LqrreproError into a one-line message and exit code 2."""


class LqrreproError(Exception):
    """A user-facing error: bad input, a missing file, a refused operation."""

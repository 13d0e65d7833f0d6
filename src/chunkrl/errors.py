"""The one exception type the CLI turns into a one-line error and a non-zero exit."""


class ChunkRLError(Exception):
    """Bad input or a corrupt artefact: reported to the user as one line, never a traceback."""

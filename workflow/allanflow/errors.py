"""Errors that end a stage with a one-line message instead of a traceback.

Kept apart from the modules that raise them so the command line can catch them without importing
those modules (and their dependencies) in every stage.

Only these mean "the input is bad"; any other exception (an OSError of a full disk, a MemoryError, a
bug) fails the job loudly, so that Snakemake removes its outputs and a rerun recomputes them.
"""


class ConfigError(Exception):
    """The configuration is unusable; the message is one line naming the key or the path."""


class InputError(Exception):
    """A session's data cannot be analysed by a stage; the message is one line, and the stage writes
    its outputs as a failed session with it as the reason."""


class IngestError(InputError):
    """The file as a whole is unusable; the message is one line naming the file."""

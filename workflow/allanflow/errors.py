"""Errors that end a stage with a one-line message instead of a traceback.

Kept apart from the modules that raise them so the command line can catch them without importing
those modules (and their dependencies) in every stage.

Only these mean "the input is bad"; any other exception (an OSError of a full disk, a MemoryError, a
bug) fails the job loudly, so that Snakemake removes its outputs and a rerun recomputes them.
"""


class ConfigError(Exception):
    """The configuration is unusable; the message is one line naming the key or the path (a line for
    each problem, once :func:`allanflow.runtime.config.located` has told them all).

    ``key``: the path of the config key at fault (``("sessions", "m1", "raw")``), by which the line of
    the file that holds it is found (:func:`allanflow.runtime.config.located`); empty when none is.
    ``more``: the other problems found with it, each a ConfigError (a config is checked whole)."""

    def __init__(self, message: str, key: tuple = (), more: tuple = ()) -> None:
        super().__init__(message)
        self.key = tuple(key)
        self.more = tuple(more)


class InputError(Exception):
    """A session's data cannot be analysed by a stage; the message is one line, and the stage writes
    its outputs as a failed session with it as the reason."""


class IngestError(InputError):
    """The file as a whole is unusable; the message is one line naming the file."""


def machine_fault(err: BaseException | None) -> bool:
    """Whether an error (or one it was raised from) is the machine's: out of disk (ENOSPC, EDQUOT), a
    file size limit (EFBIG), out of memory (ENOMEM, MemoryError) or file handles (EMFILE, ENFILE), a
    device error (EIO), a permission (EACCES, EPERM, EROFS). A reader then fails the job instead of
    calling the input broken, and a rerun, once it is fixed, reads it."""
    import errno

    names = ("ENOSPC", "EDQUOT", "EFBIG", "ENOMEM", "EMFILE", "ENFILE", "EIO", "EACCES", "EPERM", "EROFS")
    codes = {getattr(errno, name) for name in names if hasattr(errno, name)}
    while err is not None:  # libraries may wrap the OSError in an error of their own
        if isinstance(err, MemoryError) or (isinstance(err, OSError) and err.errno in codes):
            return True
        err = err.__cause__ or err.__context__
    return False

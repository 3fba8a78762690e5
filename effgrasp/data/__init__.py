"""Dataset readers, sample transforms, caching and the DataModule (see the modules of this package)."""


class DatasetError(ValueError):
    """A dataset file is missing, unreadable or malformed; the message names the file and the problem."""

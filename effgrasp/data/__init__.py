"""Dataset readers, sample transforms, caching and the DataModule (see the modules of this package)."""

from effgrasp.errors import DatasetError  # noqa: F401  (the readers' error type, defined in the leaf module)

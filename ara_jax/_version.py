"""The package version, in one small module that imports nothing (modules that record it in
their outputs import it from here, not from the package's face)."""

__version__ = "0.1.0"

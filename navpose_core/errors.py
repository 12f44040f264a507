"""navpose's error types: one per kind of problem, each message names the value, the expectation and the fix."""

from __future__ import annotations


class NavposeError(Exception):
    """Base class of every error navpose raises on purpose."""


class InvalidInputError(NavposeError, ValueError):
    """A value (tensor, image, state, range, option) has the wrong shape, dtype, range or is not finite."""


class ImageError(InvalidInputError):
    """An image or mask is malformed: wrong size or channels, not decodable, empty or mismatched mask."""


class ConfigError(NavposeError, ValueError):
    """A configuration value or file is invalid (bad YAML, wrong type, impossible combination)."""


class PluginError(NavposeError, LookupError):
    """A plugin name is unknown, ambiguous, or the plugin is broken."""


class CheckpointError(NavposeError, RuntimeError):
    """A checkpoint is missing, truncated, of the wrong layout, or does not match the model it is loaded into."""


class DatasetError(NavposeError, RuntimeError):
    """A dataset folder is missing files, holds another dataset, or a record cannot be read."""


class UnsafeFileError(NavposeError, RuntimeError):
    """A file asks to run code or to build objects that navpose refuses to unpickle."""

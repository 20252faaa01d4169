"""The controller's error types. Each message names the field and the allowed range."""

from __future__ import annotations


class ControllerError(ValueError):
    """Base class of the controller's input errors."""


class InvalidGain(ControllerError):
    """A gain is missing, of the wrong shape, non-finite or outside its allowed range."""


class UnstableGains(ControllerError):
    """The sampled-data stability check predicts that these gains diverge at this rate."""


class InvalidReference(ControllerError):
    """A reference trajectory is malformed."""

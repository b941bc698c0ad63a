"""One root exception for gpdap, split by phase (after python-can's ``exceptions.py``).

Messages say what was expected and, where there is a choice, list the valid ones.
The CLI turns any :class:`GpdapError` into a one-line message and a non-zero exit code.
"""
from __future__ import annotations


class GpdapError(Exception):
    """Root of every error gpdap raises on purpose."""


class ConfigError(GpdapError, ValueError):
    """Bad input: an option, a file, a shape that does not fit."""


class CalibrationError(ConfigError):
    """A calibration file that is missing, corrupt or physically implausible."""


class PolicyError(ConfigError):
    """A policy file that cannot be loaded or whose contract does not match."""


class SafetyError(GpdapError):
    """A command refused by the safety gate.

    ``check`` names the check that failed (e.g. ``"joint_limit"``), ``joint`` the 0-based
    joint index where one applies.
    """

    def __init__(self, message: str, *, check: str, joint: int | None = None):
        super().__init__(message)
        self.check = check
        self.joint = joint


class DriverError(GpdapError):
    """A hardware (or mock hardware) problem while talking to a device."""


class DriverInitError(DriverError):
    """A device could not be connected or initialised."""


class DriverOperationError(DriverError):
    """A device failed or reported an error while running."""


class DriverTimeoutError(DriverError, TimeoutError):
    """A device did not answer in time."""

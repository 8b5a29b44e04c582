"""Exceptions of the hardware back-end; every one names the device or joint at fault."""

from __future__ import annotations


class HardwareError(RuntimeError):
    """A device failed in a way that must stop motion (bus, camera, safety)."""


class BusError(HardwareError):
    """The servo bus cannot be opened, or a servo stopped answering or reported an error."""


class CameraError(HardwareError):
    """A camera cannot be opened or has dropped too many frames in a row."""


class FrameDropped(CameraError):
    """One capture missed a frame (or the cameras were out of sync); recoverable by holding."""


class SafetyError(HardwareError):
    """A measured state broke a safety limit (joint range, velocity); the arm must stop."""


class CalibrationError(ValueError):
    """A calibration file is malformed or does not match the arm it is used with."""

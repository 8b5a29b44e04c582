"""The real SCARA back-end: servo bus, calibration, wrist cameras, leader-arm teleoperation,
safety and policy deployment.

Nothing here imports a hardware SDK at import time: ``dynamixel_sdk`` and ``pyrealsense2``
(the ``hardware`` extra) are imported only when a device that needs them is opened, so the
simulation and the tests never need them. See ``docs/hardware.md``.
"""

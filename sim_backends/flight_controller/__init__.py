"""Emulated flight controller and precision-landing camera on MAVLink 2 (``hilgw emulate fc``).

:mod:`.truth` (what the sensors observe), :mod:`.models` (the sensors),
:mod:`.emulator` (the MAVLink device: :class:`~.emulator.FcCore`, pure, and
:class:`~.emulator.FlightControllerEmulator`, on a UDP socket).
"""

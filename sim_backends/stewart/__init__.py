"""Emulated Stewart platform controller (HSP v1 over UDP): actuators, state machine, faults.

* :mod:`.actuator`: leg dynamics (speed/acceleration limits, lag, end stops).
* :mod:`.controller`: the controller's state machine and watchdog on an injected clock.
* :mod:`.emulator`: the UDP server, network fault injection and the Python API.
* :mod:`.cli`: ``hilgw emulate stewart``.
"""

"""Emulated ABB robot controller on EGM's real wire protocol (UDP), with fault injection.

``model`` holds EGM's motion law (pure), ``faults`` the injectable fault
classes, ``emulator`` :class:`~sim_backends.abb_robot.emulator.EmulatedRobot`
(sockets, the controller thread, the Python API), ``cli`` ``hilgw emulate robot``.
"""

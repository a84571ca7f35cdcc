"""The emulated cell: robot controller, Stewart controller and flight controller + camera in
one process, on their real wire protocols, sharing one physical truth.

The robot's emulated joints move the sensor head (forward kinematics of the
cell's own robot model); the emulated platform's actuator lengths place the
deck; the flight controller and camera measure *that* head and *that* deck, in
the cell frame, as a real sensor head on the flange would.
"""

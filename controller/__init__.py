"""Pure flight, estimation, mission and kinematics math: no I/O, no clock, no bus."""

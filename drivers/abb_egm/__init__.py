"""ABB EGM (Externally Guided Motion) driver: the gateway's only path to the robot.

Layers, socket to application (abb_libegm's seam, with the tests it lacks):

==================  ==========================================================================
``schema``          the proto2 wire schema (``abb.egm``), built from a descriptor at import
``codec``           bytes ⇄ validated messages in SI; the only place of degrees and millimetres
``session``         sessions (seqno restarts, motion starts) and link statistics
``endpoint``        the UDP server thread: drain, newest datagram, source filter, reply
``limits``          the driver's own limits (IRB 7600 datasheet, the track) and their checks
``streamer``        what is sent each cycle: hold / ramp in / stream / ramp out, guarded
``driver``          :class:`~drivers.abb_egm.driver.EgmDriver`, the device lifecycle
``node``            the driver on the cell's Zenoh bus (targets, feedback, health, liveliness)
``cli``             ``hilgw driver egm``
==================  ==========================================================================

Operator's guide: ``docs/egm/README.md``; the emulated controller:
:mod:`sim_backends.abb_robot`.
"""

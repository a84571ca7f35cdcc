"""Stewart platform driver: the loop's leg targets → a checked UDP leg-length stream.

* :mod:`.protocol`: frames (SI) and the codec interface/registry, the seam to any wire.
* :mod:`.hsp`: HSP v1, the project's protocol (``docs/stewart-protocol.md``).
* :mod:`.safety`: target verdicts, ramps/tracking/stops on the shared limiter, stream audit.
* :mod:`.transport`: UDP to and from the controller address only.
* :mod:`.driver`: the decisions on an injected clock (:class:`StewartDriverCore`) and the
  device with its thread, bus and lifecycle (:class:`StewartDriver`).
* :mod:`.cli`: ``hilgw driver stewart``.
"""

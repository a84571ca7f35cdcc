"""A UDP fault-injecting proxy for any device link on loopback (``hilgw emulate netfault``)."""

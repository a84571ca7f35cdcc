"""Device drivers: a codec (bytes <-> messages) apart from the transport, one lifecycle."""

"""Emulated devices on the real wire protocols, and in-process fakes for unit tests."""

"""Composition layer: configuration, the loop process, the supervisor, REST, recorder, CLI."""

"""Built-in scenario files (TOML), loaded by :mod:`controller.scenario_spec`."""

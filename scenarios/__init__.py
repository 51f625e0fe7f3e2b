"""Scenario files (TOML) and their loading and validation (`files`), in one place."""

if __name__ != "cosim.scenarios":  # the old top-level name, from a source tree
    from cosim.core.tree import alias_self

    alias_self(__name__)
else:
    from cosim.scenarios.files import (
        BUILTIN_DIR,
        META_KEYS,
        Scenario,
        ScenarioError,
        builtin_names,
        describe_keys,
        key_limits,
        load,
        parse_override,
    )

    __all__ = [
        "BUILTIN_DIR",
        "META_KEYS",
        "Scenario",
        "ScenarioError",
        "builtin_names",
        "describe_keys",
        "key_limits",
        "load",
        "parse_override",
    ]

"""vehicles package (imported as `cosim.vehicles`)."""

if __name__ != "cosim.vehicles":  # the old top-level name, from a source tree
    from cosim.core.tree import alias_self

    alias_self(__name__)

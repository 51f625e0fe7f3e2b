"""radio package (imported as `cosim.radio`)."""

if __name__ != "cosim.radio":  # the old top-level name, from a source tree
    from cosim.core.tree import alias_self

    alias_self(__name__)

"""Re-export: the parameters live in `cosim.core.params`."""

from cosim.core.params import FailureEvent, JammingEvent, LawConstants, Params

__all__ = ["FailureEvent", "JammingEvent", "LawConstants", "Params"]

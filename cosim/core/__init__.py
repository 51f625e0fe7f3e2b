"""The floor every other part stands on: parameters, seeding, time units, shared types."""

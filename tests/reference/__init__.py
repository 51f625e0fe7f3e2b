"""Independent reference implementations the tests hold the production code to."""

"""Retrieval methods compared by the evaluation runner, one module per method."""

"""Shared parameter file and the case_study runner that starts the graph."""

"""Observers of a run: the Rerun recording."""

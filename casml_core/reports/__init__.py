"""What experiment kinds draw and summarise: figures and per-group summaries.

Below the experiment kinds and above planning: a kind imports these to
make its outputs; the application (:mod:`casml.runs`) writes them.
"""

"""The application: the runner, its executor, the unit store, reporting, figures and the CLI.

The top layer: it may import every other part of casml; nothing imports it.
"""

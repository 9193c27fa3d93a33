"""The plugin machinery: hook specifications and the pluggy plugin manager.

The application builds one :class:`casml.hooks.manager.PluginManager` per
invocation; it fills a :class:`casml.registry.Registry` (the built-in table,
then the entry points of the group ``casml``) and carries the observers'
hooks.  The learner never imports this package (nor pluggy).
"""

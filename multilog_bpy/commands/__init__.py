"""Subcommands of the ``multilog`` CLI, one module each (see ``multilog_bpy.cli``)."""

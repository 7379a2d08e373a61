"""The subcommands of ``fnp`` (see `fnp.cli`): one module per command."""

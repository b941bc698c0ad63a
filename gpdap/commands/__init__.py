"""One module per ``gpdap`` subcommand; see ``gpdap.cli.COMMANDS``."""

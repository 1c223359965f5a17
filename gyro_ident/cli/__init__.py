"""Command-line tools: ``gyro-ident <command>``; one module per command."""

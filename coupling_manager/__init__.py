"""Runs cases: the runner, the Schwarz coupling manager, metrics, result directories and the CLI."""

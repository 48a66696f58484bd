"""CLI subcommands of this package (registered into `farm` by control_pc.cli)."""


def register(subparsers) -> None:
    """Add this package's subcommands to the `farm` command's subparsers."""

"""A placeholder for a designed command that is not built yet: it says so and exits 2."""
from __future__ import annotations

import click


def not_built(name: str, issue: int) -> click.Command:
    @click.command(name=name, context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
                   help=f"NOT BUILT YET (tracked in issue #{issue}).")
    def command(**_):
        click.echo(f"gpdap {name}: not built yet (issue #{issue})", err=True)
        raise click.exceptions.Exit(2)

    return command

"""``mrta completion bash|zsh|tcsh``: a shell completion script for every command and option (shtab).

    mrta completion bash > ~/.local/share/bash-completion/completions/mrta
    mrta completion zsh > "${fpath[1]}/_mrta"

The script is generated from the same parser ``mrta`` runs, so it never goes stale.
"""

from __future__ import annotations

import argparse

SHELLS = ("bash", "zsh", "tcsh")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "completion",
        help="print a shell completion script (bash, zsh, tcsh)",
        description="Print a completion script for every mrta command and option.",
        epilog="example: mrta completion bash > ~/.local/share/bash-completion/completions/mrta",
    )
    parser.add_argument("shell", choices=SHELLS)
    parser.set_defaults(handler=run_completion)


def run_completion(args: argparse.Namespace) -> int:
    import shtab

    from mrta.runtime.cli import build_parser

    print(shtab.complete(build_parser(), shell=args.shell))
    return 0

"""``python -m vswarm_train`` (and ``torchrun -m vswarm_train``) runs the CLI."""

from .cli import main

main()

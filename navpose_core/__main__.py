"""``python -m navpose_core ...`` runs the ``navpose`` command."""

from navpose_core.commands.main import console_main

console_main()

"""``python -m controller``: the control core's commands without sessions or server."""

from controller.cli import main

main()

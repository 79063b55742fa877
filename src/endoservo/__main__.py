"""``python -m endoservo``: the same as the ``endoservo`` command."""

from endoservo.cli import main

main()

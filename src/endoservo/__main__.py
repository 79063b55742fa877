"""``python -m endoservo``: the same as the ``endoservo`` command."""

from endoservo.cli import main

if __name__ == "__main__":  # spawned worker processes import this module as __mp_main__
    main()

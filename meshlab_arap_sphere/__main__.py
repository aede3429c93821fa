"""``python -m meshlab_arap_sphere``: same as the ``arap-sphere`` command."""
import sys

from meshlab_arap_sphere.cli import main

if __name__ == "__main__":
    sys.exit(main())

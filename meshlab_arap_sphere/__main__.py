"""``python -m meshlab_arap_sphere``: same as the ``arap-sphere`` command."""
from meshlab_arap_sphere.cli import console_main

if __name__ == "__main__":
    console_main()

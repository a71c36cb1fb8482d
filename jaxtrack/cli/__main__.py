"""``python -m jaxtrack.cli``."""

from . import console

# a program only when run as one (python -m jaxtrack.cli)
if __name__ == "__main__":
    console()

"""``python -m jaxtrack.cli``."""

from . import console

# guarded: the figures' worker process (spawned) imports this module as __mp_main__
if __name__ == "__main__":
    console()

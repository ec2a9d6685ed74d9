"""`python -m acesel_lab.bench` is `acesel-bench`."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())

"""``python -m lcdzoo``: run one experiment (or a sweep with ``-m``)."""

from lcdzoo.cli import main

if __name__ == "__main__":
    main()

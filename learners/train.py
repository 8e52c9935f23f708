"""``python -m learners.train ...``: see :mod:`learners.training` (``--help`` for the flags)."""

from learners.training import main

if __name__ == "__main__":
    main()

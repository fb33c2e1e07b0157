"""`python -m ergoframe` is the `ergoframe` command."""
from ergoframe.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
